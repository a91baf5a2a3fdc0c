"""The approach's floor (``Scenario.min_height_m``): the paper's problem knows no ground.

On the genuine-PX4 suite's geometry (a carrier standing on the ground, its NFZ around it, the
lander 3 m above its home 3 m away) the paper's objective dives below the ground before climbing
into the entry ball; with the floor every phase-1 node stays above it, in the 3-DoF and the 6-DoF
plan, on both solver paths."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from companion.closed_loop import planning_scenario
from planning.planner import Planner
from planning.scenario import load_scenario

SIH = Path(__file__).resolve().parents[2] / "sitl_tests" / "px4" / "sih_quadx.toml"


@pytest.fixture(scope="module")
def scenarios() -> tuple[object, object]:
    sc = load_scenario(str(SIH))
    floored = planning_scenario(sc, 0.3, plan_floor_m=0.15)
    bare = planning_scenario(sc, 0.3)
    return bare, floored


def test_the_floor_is_the_mission_floor_lowered_to_the_pad(scenarios: tuple[object, object]) -> None:
    bare, floored = scenarios
    assert bare.min_height_m is None  # type: ignore[attr-defined]
    assert floored.min_height_m == 0.0  # type: ignore[attr-defined]  # the pad stands at z = 0
    high = dataclasses.replace(floored, min_height_m=None)
    pad_up = dataclasses.replace(
        high, pad_offset_m=np.array([0.0, 0.0, 2.0])
    )  # a pad 2 m up: the mission floor itself
    assert planning_scenario(pad_up, 0.3, plan_floor_m=0.15).min_height_m == 0.15
    own = dataclasses.replace(high, min_height_m=-1.0)
    assert planning_scenario(own, 0.3, plan_floor_m=0.15).min_height_m == -1.0  # the scenario's own wins


@pytest.mark.parametrize("backend", ["direct", "cvxpy"])
def test_plans_stay_above_the_floor_and_without_it_they_dive_below_the_ground(
    scenarios: tuple[object, object], backend: str
) -> None:
    bare, floored = scenarios
    x0 = np.array([0.0, 0.0, 3.0, 0, 0, 0, 1.0, 0, 0, 0, 0, 0, 0])
    lowest = {}
    for name, sc in (("bare", bare), ("floored", floored)):
        planner = Planner(sc, start_rate_max_radps=3.0, backend=backend)  # type: ignore[arg-type]
        res = planner.plan(x0)
        assert res.plan.status == "converged", res.plan.status
        l_node = sc.l_node  # type: ignore[attr-defined]
        z6 = res.plan.state[2:l_node, 2]
        lowest[name] = float(np.min(z6))
        if name == "floored":
            assert np.all(z6 >= -1e-6), z6
            assert res.lc is not None and np.all(res.lc.position_m[2:l_node, 2] >= -1e-6)
    assert lowest["bare"] < -0.2  # measured: 0.29 m below the ground here, 0.65 m from the service
    assert lowest["floored"] >= -1e-6
