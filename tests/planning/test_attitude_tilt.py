"""The optional attitude-tilt bound of the 6-DoF plan (``limits.max_attitude_tilt_deg``): it holds
on the plan's nodes from node 2 on in both SCP backends, it is active where the paper's problem
tilts further, the flight scenario sets it below the setpoint limit, and the file validates it."""

from __future__ import annotations

import dataclasses
import math
import tomllib
from importlib import resources

import numpy as np
import pytest

from planning.errors import InputError
from planning.model import tilt_rad
from planning.planner import Planner
from planning.scenario import load_scenario, scenario_from_dict


def _max_tilt_deg(state: np.ndarray, first: int = 1) -> float:
    return max(math.degrees(tilt_rad(q)) for q in state[first:, 6:10])


@pytest.mark.parametrize("backend", ["direct", "cvxpy"])
def test_bound_holds_and_is_active_on_the_moving_carrier_case(backend: str) -> None:
    base = load_scenario("paper-4")
    free = Planner(base, backend=backend).plan(base.start_state, 0.0).plan  # type: ignore[arg-type]
    assert _max_tilt_deg(free.state) > 20.0  # the paper's plan tilts further: the bound binds
    sc = dataclasses.replace(base, max_attitude_tilt_deg=20.0)
    r = Planner(sc, backend=backend).plan(sc.start_state, 0.0)  # type: ignore[arg-type]
    assert r.plan.usable, r.plan.message
    # the quaternion's norm drifts by ~1e-3 along a plan, so the angle may exceed by a hair
    assert _max_tilt_deg(r.plan.state) <= 20.0 + 0.3, _max_tilt_deg(r.plan.state)
    # it still lands on the pad: the terminal state is the carrier's
    pad = sc.pad_position_m(r.plan.t0_s + r.plan.t_f_s)
    assert np.linalg.norm(r.plan.state[-1, 0:3] - pad) < 1e-3


def test_a_tilted_start_is_not_bounded_at_node_1() -> None:
    """A gust may have tilted the vehicle beyond the bound: the plan starts there (node 1 is the
    measured state) and levels out, instead of failing."""
    sc = dataclasses.replace(load_scenario("paper-4"), max_attitude_tilt_deg=20.0)
    x0 = sc.start_state.copy()
    half = math.radians(30.0) / 2.0
    x0[6:10] = [math.cos(half), math.sin(half), 0.0, 0.0]  # rolled 30 deg
    r = Planner(sc, start_rate_max_radps=3.0).plan(x0, 0.0)
    assert r.plan.usable, r.plan.message
    assert math.degrees(tilt_rad(r.plan.state[0, 6:10])) == pytest.approx(30.0, abs=1e-6)
    assert _max_tilt_deg(r.plan.state, first=1) <= 20.3


def test_flight_scenario_bounds_the_tilt_below_the_setpoint_limit() -> None:
    from companion.closed_loop import PLAN_TILT_MARGIN_DEG, planning_scenario

    sc = planning_scenario(load_scenario("paper-4"), 0.3, max_tilt_deg=35.0)
    assert sc.max_attitude_tilt_deg == pytest.approx(35.0 - PLAN_TILT_MARGIN_DEG)
    assert sc.lc_tilt_max_deg == pytest.approx(35.0 - PLAN_TILT_MARGIN_DEG)  # was 80 (Table IV)
    tight = dataclasses.replace(load_scenario("paper-4"), max_attitude_tilt_deg=10.0)
    assert planning_scenario(tight, 0.3, max_tilt_deg=35.0).max_attitude_tilt_deg == 10.0


def test_scenario_field_is_validated() -> None:
    data = tomllib.loads((resources.files("planning") / "scenarios" / "paper-1.toml").read_text())
    assert scenario_from_dict(data).max_attitude_tilt_deg is None  # the paper's Problem 2
    with pytest.raises(InputError, match=r"limits.max_attitude_tilt_deg = 95: must be"):
        scenario_from_dict({**data, "limits": {"max_attitude_tilt_deg": 95}})
    ok = scenario_from_dict({**data, "limits": {"max_attitude_tilt_deg": 30}})
    assert ok.max_attitude_tilt_deg == 30.0
