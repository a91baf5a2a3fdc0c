"""In-process closed loop (companion.closed_loop) and the ``avc-lander sim`` command."""

from __future__ import annotations

import dataclasses
import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from companion.closed_loop import LoopConfig, run_closed_loop, simulate_scenario
from mav_link.mock.contact import check_contact
from mav_link.mock.vehicle import Disturbances, VehicleSim
from planning.carrier import CarrierMotion, StaticCarrier
from planning.model import QuadrotorParams
from planning.scenario import load_scenario
from planning.trajectory import Plan
from tracking.nmpc import NmpcConfig, NmpcTracker
from tracking.reference import vertical_plan

P = QuadrotorParams()
PAD = (0.0, 0.0, 0.5)


def _descent(dist: Disturbances, *, planner=None, seed: int = 1, hover_true: float | None = None):
    x0 = P.hover_state([0.0, 0.0, 2.0])
    plan = vertical_plan(P, x0[0:3], PAD[2], 3.0, end_vz_mps=-0.2)
    car = StaticCarrier(PAD)
    h = 0.5 * (1 + dist.mass_error_fraction) if hover_true is None else hover_true
    veh = VehicleSim(P, x0, np.random.default_rng(seed), dist, hover_thrust_normalized=h)
    tracker = NmpcTracker(P, NmpcConfig(post_plan_descent_mps=0.2))
    return run_closed_loop(
        params=P,
        start_state=x0,
        carrier=car,
        pad_position_m=car.position_m,
        pad_velocity_mps=car.velocity_mps,
        initial_plan=plan,
        vehicle=veh,
        tracker=tracker,
        contact=check_contact,
        planner=planner,
        config=LoopConfig(replan_hz=10.0 if planner is not None else 0.0, max_time_s=6.0),
    )


def test_lands_a_descent_under_default_disturbances() -> None:
    r = _descent(Disturbances.mild())
    assert r.landed and r.outcome == "touchdown"
    assert r.touchdown_error_m < 0.05
    assert r.touchdown_relative_speed_mps < 0.4
    assert r.tracking_rmse_m < 0.03
    assert r.fallbacks == 0
    # independent check of the recorded end: the true position is on the pad
    assert np.linalg.norm(r.log.pos_true_m[-1][0:2] - np.array(PAD[0:2])) < 0.06
    assert abs(r.log.pos_true_m[-1][2] - PAD[2]) < 0.05


def test_hover_thrust_estimator_learns_a_mass_error() -> None:
    dist = dataclasses.replace(Disturbances.none(), mass_error_fraction=0.10)
    r = _descent(dist)
    assert r.landed
    # heavier vehicle, same motors: it needs 10 % more throttle than the nominal 0.5
    assert r.log.hover_thrust[-1] == pytest.approx(0.55, abs=0.015)
    assert r.log.hover_thrust[0] == pytest.approx(0.5, abs=0.01)


class _SlowShiftPlanner:
    """A stand-in replanner: a fresh descent from the given state, after ``delay_s`` of work."""

    def __init__(self, delay_s: float, fail: bool = False) -> None:
        self.delay_s = delay_s
        self.fail = fail
        self.calls = 0

    def plan(
        self,
        start_state: np.ndarray,
        t_now_s: float,
        /,
        *,
        carrier: CarrierMotion,
        warm_start: Plan | None,
    ):
        self.calls += 1
        time.sleep(self.delay_s)
        if self.fail:
            raise RuntimeError("planner down")
        assert warm_start is not None
        remaining = warm_start.t0_s + warm_start.t_f_s - t_now_s
        plan = vertical_plan(
            P,
            start_state[0:3],
            PAD[2],
            remaining,
            end_vz_mps=-0.2,
            start_vz_mps=float(start_state[5]),
            t0_s=t_now_s,
        )
        return type("R", (), {"plan": plan})()


def test_replans_take_effect_after_their_measured_compute_time() -> None:
    planner = _SlowShiftPlanner(0.03)
    r = _descent(Disturbances.mild(), planner=planner)
    assert r.landed and planner.calls >= 10
    assert r.replans == planner.calls
    assert r.log.replan_activation
    for t_start, t_active in r.log.replan_activation:
        assert t_active - t_start >= 0.03
    assert r.replan_ms_p50 >= 30.0
    assert 5.0 <= r.replan_rate_hz <= 11.0
    # while the replanner runs, a 30 ms planner keeps the 10 Hz schedule; it stops before the end
    assert 0.0 < r.replan_active_s < r.t_end_s
    assert 9.0 <= r.replan_rate_active_hz <= 10.5
    assert r.replan_rate_active_hz > r.replan_rate_hz


def test_a_failing_planner_is_an_event_and_the_first_plan_is_flown() -> None:
    r = _descent(Disturbances.mild(), planner=_SlowShiftPlanner(0.0, fail=True))
    assert r.landed
    assert r.replans_failed == r.replans > 0
    assert any("replan_error" in e for e in r.events)


def test_cli_help_does_not_import_heavy_modules() -> None:
    code = (
        "import sys, companion.cmd_sim as m, argparse; p = argparse.ArgumentParser();"
        " m.add_arguments(p); bad = [x for x in ('casadi', 'cvxpy', 'matplotlib') if x in sys.modules];"
        " print(bad); sys.exit(1 if bad else 0)"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stdout + out.stderr


@pytest.mark.parametrize(
    "argv",
    [
        ["sim", "paper-1", "--wind", "-1"],
        ["sim", "paper-1", "--mass-error", "nan"],
        ["sim", "paper-1", "--compute-factor", "0"],
        ["sim", "paper-1", "--out", "/nonexistent-dir/RUN.json"],
        ["sim", "no-such-scenario"],
        ["sim", "paper-1", "--compute-s", "-1"],
    ],
)
def test_cli_rejects_bad_input_with_one_line(argv: list[str], capsys: pytest.CaptureFixture) -> None:
    from companion.cli import main

    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("avc-lander sim: error:")


@pytest.mark.slow
def test_cli_flies_the_core_and_writes_the_report_keys_and_plot(tmp_path: Path, capsys) -> None:
    """``sim`` = the guidance core on the mock in virtual time: RUN.json has REPORT.json's keys
    (one report for run, demo and sim) and the mock's truth agrees that it landed."""
    from companion.cli import main

    out, png = tmp_path / "run.json", tmp_path / "run.png"
    rc = main(["sim", "paper-1", "--seed", "3", "--compute-s", "0.15", "--out", str(out), "--plot", str(png)])
    d = json.loads(out.read_text())
    keys = {
        "landed",
        "final_state",
        "touchdown_error_m",
        "touchdown_relative_speed_mps",
        "tracking_rmse_m",
        "nmpc_ms",
        "replans",
        "replan_rate_hz",
        "replan_active_s",
        "replan_ms",
        "max_tilt_deg",
        "rotor_thrust_violation_n",
        "events",
        "event_log",
        "failsafes",
        "setpoint_rate_hz",
        "mission",
        "truth",
    }
    assert keys <= set(d)
    assert rc == (0 if d["landed"] else 1)
    assert d["landed"] and d["truth"]["touchdown"] and not d["truth"]["crashed"]
    assert d["replans"] >= 1 and d["replan_rate_hz"] > 0
    assert d["touchdown_error_m"] < 0.25 and d["touchdown_relative_speed_mps"] < 0.5
    assert png.stat().st_size > 10_000
    assert "final state: landed" in capsys.readouterr().out


# ---- slow: real planner, replanning, all paper scenarios -------------------------------------
@pytest.mark.slow
@pytest.mark.parametrize("name", ["paper-1", "paper-2", "paper-3", "paper-4"])
def test_paper_scenarios_land(name: str) -> None:
    sc = load_scenario(name)
    moving = sc.moving_carrier
    off = simulate_scenario(sc, seed=0, replan=False).result
    # replans take effect after a fixed 0.15 s (a pessimistic compute time): reproducible runs
    on = simulate_scenario(sc, seed=0, replan=True, loop_config=LoopConfig(replan_delay_s=0.15)).result
    for r in (off, on):
        assert r.landed, r.events[-5:]
        assert r.touchdown_error_m < (0.10 if moving else 0.06)  # targets 6 / 3 cm
        assert r.touchdown_relative_speed_mps < 0.45  # target 0.3 m/s
        assert r.fallbacks == 0
        assert r.max_tilt_deg < 40.0
    # the tracker on one plan (target 3 cm); with replanning the reference itself moves
    assert off.tracking_rmse_m < 0.06
    assert on.tracking_rmse_m < 0.15
    assert on.replans > 0 and on.replan_rate_hz >= 5.0


@pytest.mark.slow
@pytest.mark.parametrize("name", ["paper-1", "paper-4"])
def test_replanning_does_not_make_touchdown_worse_under_wind(name: str) -> None:
    sc = load_scenario(name)
    dist = dataclasses.replace(Disturbances.mild(), wind_mean_enu_mps=(1.857, 0.743, 0.0))  # 2 m/s
    off = simulate_scenario(sc, seed=2, replan=False, disturbances=dist).result
    on = simulate_scenario(
        sc, seed=2, replan=True, disturbances=dist, loop_config=LoopConfig(replan_delay_s=0.15)
    ).result
    assert off.landed and on.landed
    assert on.touchdown_error_m <= off.touchdown_error_m + 0.02
    assert on.touchdown_relative_speed_mps <= max(off.touchdown_relative_speed_mps + 0.1, 0.3)


def test_compiled_tracker_gives_the_same_setpoints(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """The C-compiled linearization is the same function: same setpoints to 1e-9."""
    import shutil

    from companion.closed_loop import compile_tracker
    from planning.trajectory import hover_plan

    a = NmpcTracker(P, NmpcConfig())
    b = NmpcTracker(P, NmpcConfig())
    status = compile_tracker(b, str(tmp_path))
    if shutil.which("gcc") is None and shutil.which("cc") is None:
        assert status == "nmpc interpreted (no C compiler)"
        return
    assert status.startswith("nmpc compiled"), status
    plan = hover_plan(P, np.array([0.3, 0.0, 1.0]), 5.0)
    a.set_plan(plan)
    b.set_plan(plan)
    x = P.hover_state([0.0, 0.1, 0.9])
    for k in range(5):
        sa, sb = a.update(0.02 * k, x), b.update(0.02 * k, x)
        assert np.allclose(sa.q_enu_flu_wxyz, sb.q_enu_flu_wxyz, atol=1e-9)
        assert abs(sa.thrust_n - sb.thrust_n) < 1e-9
    import planning.codegen as codegen

    real_source = codegen.c_source
    sources: list[str] = []
    monkeypatch.setattr(codegen, "c_source", lambda stem, fns: sources.append(stem) or real_source(stem, fns))
    assert compile_tracker(NmpcTracker(P, NmpcConfig()), str(tmp_path)).startswith("nmpc compiled (cached")
    assert sources == []  # the same function again: its library remembered, no C source generated

    def no_build(*args: object, **kwargs: object) -> None:
        raise OSError("nothing is built in this test")

    # a tracker of another horizon is another function: never given the library remembered
    monkeypatch.setattr(codegen, "cached_library", no_build)
    other = compile_tracker(
        NmpcTracker(P, NmpcConfig(n_intervals=NmpcConfig().n_intervals + 2)), str(tmp_path)
    )
    assert other == "nmpc interpreted (compile failed: OSError)" and sources == ["qp_data"]
