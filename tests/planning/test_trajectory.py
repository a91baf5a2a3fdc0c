"""Plan: sampling with FOH controls follows the true dynamics; JSON round trip; replanning."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from planning.model import rk4_step
from planning.planner import Planner, PlanResult
from planning.scenario import Scenario
from planning.trajectory import _SUBSTEPS, Plan, hover_plan
from tests.planning.conftest import solved


def test_sample_hits_nodes_and_interpolates_controls(
    paper_case: tuple[Scenario, Planner, PlanResult],
) -> None:
    p = paper_case[2].plan
    for k in (0, 5, len(p.t_s) - 1):
        s = p.sample(p.t_s[k])
        assert np.allclose(s.state[0:6], p.state[k, 0:6], atol=1e-9)
        assert np.allclose(s.rotor_thrust_n, p.rotor_thrust_n[k])
    tm = 0.5 * (p.t_s[3] + p.t_s[4])
    assert np.allclose(p.sample(tm).rotor_thrust_n, 0.5 * (p.rotor_thrust_n[3] + p.rotor_thrust_n[4]))
    # between nodes the sample is the true dynamics integrated from the node
    x = p.state[3].copy()
    u3, u4 = p.rotor_thrust_n[3], p.rotor_thrust_n[4]
    steps = 200
    dt = (tm - p.t_s[3]) / steps
    h = p.t_s[4] - p.t_s[3]
    for j in range(steps):
        a0, a1 = j * dt / h, (j + 1) * dt / h
        x = rk4_step(x, u3 + (u4 - u3) * a0, u3 + (u4 - u3) * a1, dt, p.params)
    assert np.allclose(p.sample(tm).state[0:6], x[0:6], atol=1e-4)
    # outside the horizon: clamped, never NaN
    assert np.all(np.isfinite(p.sample(-5.0).state)) and np.all(np.isfinite(p.sample(1e9).state))
    assert np.all(np.isfinite(p.sample(float("nan")).state))


def test_sample_many_is_sample_vectorized_and_the_table_is_the_numpy_rk4_chain(
    paper_case: tuple[Scenario, Planner, PlanResult],
) -> None:
    """The dense table comes from one mapped CasADi call; it must equal the same RK4 chain done
    step by step with the independent numpy transcription (rk4_step), and the vectorized sampler
    must return exactly what the scalar one does, also outside [0, t_f] and for NaN."""
    p = paper_case[2].plan
    fresh = Plan(p.t_s, p.state, p.rotor_thrust_n, p.t_l_s, p.t_f_s, p.status, p.params)
    n_sub = _SUBSTEPS
    k = 7
    h = (p.t_s[k + 1] - p.t_s[k]) / n_sub
    u0, u1 = p.rotor_thrust_n[k], p.rotor_thrust_n[k + 1]
    # the table row at the last substep of interval k: n_sub - 1 RK4 steps from node k
    x_tab = fresh.sample_many(np.array([p.t_s[k] + (n_sub - 1) * h]))[0][0]
    x_ref = p.state[k].copy()
    for j in range(n_sub - 1):
        x_ref = rk4_step(x_ref, u0 + (u1 - u0) * j / n_sub, u0 + (u1 - u0) * (j + 1) / n_sub, h, p.params)
    x_ref[6:10] /= np.linalg.norm(x_ref[6:10])
    assert np.allclose(x_tab, x_ref, atol=1e-12)
    ts = np.concatenate([np.linspace(-1.0, p.t_f_s + 1.0, 301), [float("nan"), float("inf")]])
    xs, us = fresh.sample_many(ts)
    assert xs.shape == (len(ts), 13) and us.shape == (len(ts), 4)
    for i, t in enumerate(ts):
        s = fresh.sample(float(t))
        assert np.array_equal(s.state, xs[i]) and np.array_equal(s.rotor_thrust_n, us[i])


def test_a_failed_table_build_leaves_nothing_half_built(
    paper_case: tuple[Scenario, Planner, PlanResult], monkeypatch: pytest.MonkeyPatch
) -> None:
    """A sampling-table build that fails half-way (the RK4 chain raising) raises its own error and
    leaves no half table: the next sample builds it whole and equals a fresh plan's. A plan that
    arrives with half a table (a pickle of one) is rebuilt, not an assertion."""
    import planning.trajectory as tr

    p = paper_case[2].plan
    fresh = Plan(p.t_s, p.state, p.rotor_thrust_n, p.t_l_s, p.t_f_s, p.status, p.params)
    ref = fresh.sample_many(np.linspace(0.0, p.t_f_s, 50))[0]
    broken = Plan(p.t_s, p.state, p.rotor_thrust_n, p.t_l_s, p.t_f_s, p.status, p.params)

    def failing(*_a: object) -> object:
        raise RuntimeError("chain failed")

    monkeypatch.setattr(tr, "_mapped_chain", failing)
    with pytest.raises(RuntimeError, match="chain failed"):
        broken.sample(0.5)
    assert broken._dense_t is None and broken._dense_x is None
    monkeypatch.undo()
    assert np.array_equal(broken.sample_many(np.linspace(0.0, p.t_f_s, 50))[0], ref)
    half = Plan(p.t_s, p.state, p.rotor_thrust_n, p.t_l_s, p.t_f_s, p.status, p.params)
    half._dense_t = fresh._dense_t
    assert np.array_equal(half.sample_many(np.linspace(0.0, p.t_f_s, 50))[0], ref)


def test_json_round_trip(tmp_path: Path) -> None:
    p = solved("paper-4")[2].plan
    f = tmp_path / "plan.json"
    p.save(f)
    q = Plan.load(f)
    assert q.status == p.status and q.t_l_s == p.t_l_s and q.t_f_s == p.t_f_s and q.params == p.params
    assert np.array_equal(q.state, p.state) and np.array_equal(q.rotor_thrust_n, p.rotor_thrust_n)
    bad = json.loads(f.read_text())
    bad["status"] = "great"
    with pytest.raises(ValueError, match="status"):
        Plan.from_dict(bad)


def test_hover_plan_stays_hover() -> None:
    sc = solved("paper-1")[0]
    p = hover_plan(sc.params, np.array([1.0, 2.0, 3.0]), 2.0)
    for t in np.linspace(0, 2, 9):
        assert np.allclose(p.sample(t).state, sc.params.hover_state([1.0, 2.0, 3.0]), atol=1e-12)


def test_replan_from_the_flown_state_warm_starts(paper_case: tuple[Scenario, Planner, PlanResult]) -> None:
    """0.5 s into the plan, replanning from where the plan says the vehicle is, warm-started from
    the shifted plan, converges no slower than the cold start and ends on the carrier. (The end time
    may move: the paper's objective sums over a fixed node count, so it is not time-consistent.)"""
    sc, planner, r = paper_case
    p = r.plan
    t_now = 0.5
    x_now = p.sample(t_now).state
    r2 = planner.plan(x_now, t_now, warm_start=p, max_iterations=50)
    assert r2.init == "warm" and r2.phase == "approach"
    assert r2.plan.status == "converged"
    assert r2.scp.iterations <= r.scp.iterations  # no worse than the cold start
    # a warm replan capped below what it needs is still dynamically feasible when (55) holds
    r3 = planner.plan(x_now, t_now, warm_start=p, max_iterations=2)
    assert r3.scp.iterations <= 2
    assert r3.plan.usable == (r3.scp.virtual_control_l1 <= sc.scp.eps_vc)
    assert np.allclose(r2.plan.state[0], x_now, atol=1e-7)
    assert np.linalg.norm(r2.plan.state[-1, 0:3] - sc.pad_position_m(t_now + r2.plan.t_f_s)) < 1e-4


def test_replan_in_the_descent_phase(paper_case: tuple[Scenario, Planner, PlanResult]) -> None:
    sc, planner, r = paper_case
    p = r.plan
    t_now = p.t_l_s + 0.3 * (p.t_f_s - p.t_l_s)
    r2 = planner.plan(p.sample(t_now).state, t_now, warm_start=p)
    assert r2.phase == "descent"
    assert r2.plan.usable, r2.plan.message
    assert np.linalg.norm(r2.plan.state[-1, 3:6] - sc.pad_velocity_mps(t_now + r2.plan.t_f_s)) < 1e-4


@pytest.mark.parametrize("name", ["paper-2", "paper-4"])
def test_receding_horizon_replans_along_a_perturbed_flight(name: str) -> None:
    """What the service does: replan every 0.25 s from a noisy state near the plan, warm-started
    from the last good plan. Every replan is usable, touchdown is not postponed when the t_f
    anchor is asked for, and once past the entry node the planner stays in the descent variant."""
    sc, planner, r = solved(name)
    p = r.plan
    rng = np.random.default_rng(7)
    prev = p
    phases = []
    for t in np.arange(0.25, p.t_f_s - 0.35, 0.25):
        x = p.sample(t).state.copy()
        x[0:3] += rng.normal(0.0, 0.02, 3)
        x[3:6] += rng.normal(0.0, 0.05, 3)
        r2 = planner.plan(x, float(t), warm_start=prev, max_iterations=10, tf_anchor_weight=1000.0)
        assert r2.plan.usable, (t, r2.plan.message)
        end = r2.plan.state[-1, 0:3]
        assert np.linalg.norm(end - sc.pad_position_m(t + r2.plan.t_f_s)) < 1e-3
        phases.append(r2.phase)
        assert abs((t + r2.plan.t_f_s) - p.t_f_s) < 0.1
        prev = r2.plan
    assert "descent" in phases
    first = phases.index("descent")
    assert all(ph == "descent" for ph in phases[first:])


def test_non_finite_start_gives_a_failed_plan_not_an_exception() -> None:
    sc, planner, r = solved("paper-1")
    x = sc.start_state.copy()
    x[4] = float("nan")
    for kwargs in ({}, {"warm_start": r.plan}):
        bad = planner.plan(x, 0.5, **kwargs)  # type: ignore[arg-type]
        assert bad.plan.status == "failed" and not bad.plan.usable
        assert "not finite" in bad.plan.message
    assert not planner.plan(sc.start_state, float("inf")).plan.usable


@pytest.mark.parametrize("name", ["paper-1", "paper-2", "paper-3", "paper-4"])
def test_cold_plans_from_live_states_are_usable(name: str) -> None:
    """What the service does when it engages: no guess applies (t_now != 0), so the time of flight
    is searched from a noisy state near the scenario's start; every such plan must be flyable."""
    sc, planner, _ = solved(name)
    rng = np.random.default_rng(11)
    for k in range(3):
        x = sc.start_state.copy()
        x[0:3] += rng.normal(0.0, 0.05, 3)
        x[3:6] += rng.normal(0.0, 0.05, 3)
        r = planner.plan(x, 1.0 + k)
        assert r.flight_time is not None  # the search ran
        assert r.plan.usable, r.plan.message
        assert np.linalg.norm(r.plan.state[-1, 0:3] - sc.pad_position_m(1.0 + k + r.plan.t_f_s)) < 1e-4
