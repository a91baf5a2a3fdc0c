"""Where a replan starts: the state the NMPC flew from this tick (the measurement rolled over its
age and the actuation lag), moved along the tracked reference to the plan's start. From the
measurement as of now, on genuine PX4 (command_latency_s 0.12) the replans started 7 cm above
the reference they replaced on average, and each replan forgave that instead of the tracker
closing it."""

from __future__ import annotations

import numpy as np
import pytest

from companion.guidance import GuidanceCore
from planning.planner import Planner
from planning.scenario import load_scenario
from tests.companion.test_replan_budget import _core as _budget_core


def _core() -> tuple[GuidanceCore, np.ndarray]:
    """The budget tests' core (paper-1, APPROACH, the vehicle at the scenario's start at t = 0),
    tracking the planner's plan from there."""
    core = _budget_core(0.0)
    sc = load_scenario("paper-1")
    plan = Planner(sc).plan(sc.start_state, 0.0).plan
    core.plans.landing = core.plans.tracked = plan
    return core, sc.start_state


def test_a_replan_starts_from_the_state_the_nmpc_flew_from() -> None:
    core, x = _core()
    plan = core.plans.tracked
    assert plan is not None
    now = 0.0
    # this tick's prediction: 0.12 s ahead, 0.2 m above the measurement (a lagging estimate)
    x_pred = np.array(x, dtype=float)
    x_pred[2] += 0.2
    t_ctrl = now + 0.12
    core._last_prediction = (x_pred, t_ctrl)
    req = core.plan_request(now)
    assert req is not None
    b = plan.sample(req.t_now_s - plan.t0_s).state
    a = plan.sample(t_ctrl - plan.t0_s).state
    assert np.allclose(req.state[0:6], x_pred[0:6] + b[0:6] - a[0:6], atol=1e-9)
    # without a prediction (not engaged at the last tick): the measurement as of now
    core._rp.in_flight = None
    core._rp.next_s = now
    core._last_prediction = None
    req2 = core.plan_request(now)
    assert req2 is not None and req2.t_now_s == pytest.approx(req.t_now_s)
    a_now = plan.sample(now - plan.t0_s).state
    assert np.allclose(req2.state[0:6], np.asarray(x[0:6]) + b[0:6] - a_now[0:6], atol=1e-9)
    assert abs(float(req.state[2] - req2.state[2])) > 0.1  # the test has teeth
