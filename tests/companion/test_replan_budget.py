"""The warm replan's compute budget (``rates.replan_budget_s``, real-time SCP in the service): the
core puts it on warm requests only, the worker's ``answer`` hands it to the planner, and a virtual
flight keeps it on its modelled clock. Why: on a computer 3x slower than the quiet figures,
unbudgeted warm replans took 0.6-1.5 s beside the NMPC, arrived late and aborted the landing."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from companion.config import config_from_dict
from companion.guidance import GuidanceCore
from companion.mission import State
from companion.replanner import PlanReply, PlanRequest, answer
from mav_link.states import VehicleState, frozen_array
from planning.errors import InputError
from planning.planner import Planner
from planning.scenario import load_scenario


class _Recorder:
    """A planner that records what it was asked for and fails (the reply says so)."""

    def __init__(self) -> None:
        self.kwargs: dict[str, Any] = {}

    def plan(self, state: Any, t_now_s: float, **kwargs: Any) -> Any:
        self.kwargs = kwargs
        raise RuntimeError("recorded")


def _core(budget: float) -> GuidanceCore:
    cfg = config_from_dict({"scenario": "paper-1", "rates": {"replan_budget_s": budget}})
    core = GuidanceCore(cfg, auto_start=True, t0_s=0.0, compile_nmpc=False)
    core.planner_ready = True
    core.mission.state = State.APPROACH
    sc = load_scenario("paper-1")
    x = sc.start_state
    core.on_vehicle(
        VehicleState(
            system_id=1,
            source_message="LOCAL_POSITION_NED",
            time_s=0.0,
            time_boot_ms=1,
            pos_enu_m=frozen_array(x[0:3]),
            vel_enu_mps=frozen_array(x[3:6]),
            q_enu_flu_wxyz=frozen_array(x[6:10]),
            rates_flu_radps=frozen_array(x[10:13]),
            position_time_s=0.0,
            attitude_time_s=0.0,
        )
    )
    for k in range(10):  # a static carrier at the scenario's pad
        p = sc.carrier.position_m(0.0)
        core.carrier_est.update(0.1 * k, p, np.zeros(3), 0)
    return core


def test_only_warm_requests_carry_the_budget() -> None:
    core = _core(0.1)
    cold = core.plan_request(0.0)
    assert cold is not None and cold.warm_start is None and cold.budget_s is None
    core._rp.in_flight = None
    sc = load_scenario("paper-1")
    core.plans.landing = Planner(sc).plan(sc.start_state, 0.0).plan
    warm = core.plan_request(1.0)
    assert warm is not None and warm.warm_start is not None and warm.budget_s == pytest.approx(0.1)
    off = _core(0.0)
    off.plans.landing = core.plans.landing
    req = off.plan_request(1.0)
    assert req is not None and req.warm_start is not None and req.budget_s is None


def test_answer_hands_the_budget_to_the_planner_and_a_failure_is_a_reply() -> None:
    sc = load_scenario("paper-1")
    rec = _Recorder()
    req = PlanRequest(3, 0.0, sc.start_state, sc.carrier, None, 0.07)
    rep = answer(rec, req)
    assert rec.kwargs["budget_s"] == 0.07
    assert not rep.ok and rep.status == "error" and "recorded" in rep.message


def test_a_budget_stops_a_warm_replan_after_its_first_iteration_with_a_usable_plan() -> None:
    sc = load_scenario("paper-4")
    planner = Planner(sc, start_rate_max_radps=3.0)
    prev = planner.plan(sc.start_state, 0.0).plan
    t = 0.5
    x = prev.sample(t).state.copy()
    x[0:3] += np.array([0.05, -0.04, 0.03])  # a tracking error, so the warm start needs work
    free = planner.plan(x, t, warm_start=prev)
    tight = answer(planner, PlanRequest(1, t, x, sc.carrier, prev, 1e-4))
    assert free.scp.iterations >= 2
    assert tight.ok and tight.plan is not None and tight.plan.usable
    again = planner.plan(x, t, warm_start=prev, budget_s=1e-4)
    assert again.scp.iterations == 1 and again.scp.deadline_hit


def test_the_report_times_warm_replans_apart_from_cold_plans() -> None:
    """``warm_replan_ms`` is the real-time SCP's figure: a cold plan (several times slower) in
    ``replan_ms`` must not be in it."""
    from companion.status import report_dict

    core = _core(0.1)
    cold = core.plan_request(0.0)
    assert cold is not None and cold.warm_start is None
    core.on_plan_reply(0.2, PlanReply(cold.seq, False, None, "failed", "test", 140.0, "approach"))
    sc = load_scenario("paper-1")
    core.plans.landing = Planner(sc).plan(sc.start_state, 0.0).plan
    for k, ms in enumerate((20.0, 30.0)):
        core._rp.fresh_needed = False  # a failed reply asks for a cold plan next: warm-start anyway
        warm = core.plan_request(1.0 + k)
        assert warm is not None and warm.warm_start is not None
        core.on_plan_reply(1.05 + k, PlanReply(warm.seq, False, None, "failed", "test", ms, "approach"))
    assert core.rec.replan_ms == [140.0, 20.0, 30.0]
    assert core.rec.warm_replan_ms == [20.0, 30.0]
    d = report_dict(core, final_state="holding", duration_s=3.0, malformed=0, counters={})
    assert d["warm_replan_ms"]["p50"] == pytest.approx(25.0)
    assert d["replan_ms"]["p50"] == pytest.approx(30.0)


@pytest.mark.parametrize("value", [-0.1, 0.005, 3.0])
def test_a_bad_budget_names_the_field(value: float) -> None:
    with pytest.raises(InputError, match=r"rates\.replan_budget_s"):
        config_from_dict({"rates": {"replan_budget_s": value}})


def test_a_plan_that_ended_without_the_terminal_descent_is_replaced_by_a_fresh_one() -> None:
    """Near its end the last plan is flown out (no replan); once it has ended with the approach
    still on (the carrier moved on), a fresh (cold) plan is asked for, not never again."""
    core = _core(0.1)
    sc = load_scenario("paper-1")
    plan = Planner(sc).plan(sc.start_state, 0.0).plan
    core.plans.landing = plan
    end = plan.t0_s + plan.t_f_s
    assert core.plan_request(end - 0.3) is None  # within replan_min_remaining_s: flown out
    req = core.plan_request(end + 0.5)
    assert req is not None and req.warm_start is None and req.budget_s is None


@pytest.mark.parametrize(
    ("cold_plan_ms", "lead_s"),
    [(None, 0.6), (1300.0, 1.1 * 1.3 + 0.03), (100.0, 0.6), (9000.0, 3.0), (float("nan"), 0.6)],
)
def test_the_first_plan_is_asked_for_as_far_ahead_as_the_timed_cold_plan_took(
    cold_plan_ms: float | None, lead_s: float
) -> None:
    """Beside a busy process on a slower computer a first plan took 1.2-1.4 s: asked for 0.6 s
    ahead, every landing's first plan arrived late and was discarded. The worker's cold plan at
    start sets the first lead (never under 0.6 s, never over 3 s, nothing from a failed timing)."""
    core = _core(0.1)
    core.on_planner_ready(0.0, 1.0, 1.0, cold_plan_ms=cold_plan_ms)
    req = core.plan_request(0.0)
    assert req is not None and req.warm_start is None
    assert req.t_now_s == pytest.approx(lead_s)


def test_the_worker_times_one_whole_cold_plan_of_its_scenario() -> None:
    """The timing is of a whole plan from the scenario's start (no iteration cap, no budget), and
    nan when the planner fails (the warm-up proved it; a bad start is no reason to refuse to serve)."""
    import time

    from companion.replanner import _timed_cold_plan

    sc = load_scenario("paper-1")

    class _Slow(_Recorder):
        scenario = sc

        def plan(self, state: Any, t_now_s: float, **kwargs: Any) -> Any:
            self.kwargs = kwargs
            self.state = np.asarray(state)
            time.sleep(0.2)
            return None

    class _Failing(_Recorder):
        scenario = sc

    slow = _Slow()
    assert _timed_cold_plan(slow) >= 200.0  # a lower bound only: load can only add to it
    assert slow.kwargs == {} and np.array_equal(slow.state, sc.start_state)
    assert np.isnan(_timed_cold_plan(_Failing()))
