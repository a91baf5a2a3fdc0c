"""``sitl_tests/px4/budget.py``: the error budget of a recorded PX4 SIH flight, checked on synthetic
flights with known errors and on the recorded genuine-PX4 rehearsal in ``sitl_tests/data``."""

from __future__ import annotations

import importlib.util
import json
import math
import sys
from pathlib import Path
from types import ModuleType

import numpy as np
import pytest

HERE = Path(__file__).resolve().parent
DATA = HERE / "data"


def _load() -> ModuleType:
    spec = importlib.util.spec_from_file_location("avc_px4_budget", HERE / "px4" / "budget.py")
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod  # dataclasses look their module up there
    spec.loader.exec_module(mod)
    return mod


bud = _load()

OMEGA = 1.0 / 1.5  # rad/s: the suite's carrier, 1 m/s on a 1.5 m circle


def _circle(t: np.ndarray, phase: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """ENU position (K, 3) and velocity (K, 3) on the suite's circle, 2 m up."""
    a = OMEGA * t + phase
    p = np.stack([1.5 * np.cos(a), 1.5 * np.sin(a), np.full_like(t, 2.0)], axis=1)
    v = np.stack([-np.sin(a), np.cos(a), np.zeros_like(t)], axis=1)
    return p, v


def test_estimate_errors_find_the_time_shift_and_tell_coupled_from_independent_errors() -> None:
    t = np.arange(0.0, 20.0, 0.032)  # PX4's ~31 Hz LOCAL_POSITION_NED
    tt = np.arange(-1.0, 21.0, 0.04)  # SIH truth, 25 Hz
    pt, vt = _circle(tt)
    truth = bud.Truth(tt + 1000.0, pt, vt)
    p_true, v_true = _circle(t + 0.06)  # truth stamped 0.06 s late: the estimate at t is truth at t + 0.06
    # a velocity error and the position error it integrates to (an estimate consistent in itself)
    ev = np.stack([0.05 * np.sin(2.0 * t), 0.04 * np.cos(1.3 * t + 0.5), 0.03 * np.sin(0.7 * t)], axis=1)
    ep = np.stack(
        [-0.025 * np.cos(2.0 * t), 0.04 / 1.3 * np.sin(1.3 * t + 0.5), -0.03 / 0.7 * np.cos(0.7 * t)], 1
    )
    coupled = bud.Samples(t + 1000.0, p_true + ep, v_true + ev)
    e = bud.estimate_errors(coupled, truth, 1001.0, 1019.0)
    assert e.shift_s == pytest.approx(0.06, abs=0.006)
    assert min(e.coupling) > 0.95, e
    assert e.pos_rms_m[0] == pytest.approx(0.025 / math.sqrt(2), rel=0.1)
    assert e.vel_rms_mps[0] == pytest.approx(0.05 / math.sqrt(2), rel=0.1)
    # the same velocity error beside an independent position error: no coupling
    rng = np.random.default_rng(3)
    ep_ind = np.stack(
        [0.02 * np.sin(0.9 * t + 1.0), 0.02 * np.cos(3.1 * t), 0.01 * rng.standard_normal(len(t))], 1
    )
    e2 = bud.estimate_errors(bud.Samples(t + 1000.0, p_true + ep_ind, v_true + ev), truth, 1001.0, 1019.0)
    assert max(abs(c) for c in e2.coupling) < 0.3, e2


def test_rehearsal_budget_recovers_each_term_along_across_and_up() -> None:
    t0_unix = 5000.0
    ts = np.arange(0.0, 12.0, 0.033)  # service clock
    tt = np.arange(-1.0, 13.0, 0.04)
    pc, vc = _circle(tt)
    clr = np.array([0.0, 0.0, 0.5])
    # the lander trails the carrier by 0.06 m along its track and sits 0.04 m high: its truth is
    # the carrier + clearance + that offset; its estimate is 0.01 m ahead along the track of its
    # truth, the reference 0.05 m further ahead, the pad estimate 0.02 m left of the true pad
    ang = OMEGA * tt
    along_t = np.stack([-np.sin(ang), np.cos(ang)], axis=1)
    left_t = np.stack([-along_t[:, 1], along_t[:, 0]], axis=1)

    def off(a: float, c: float, u: float, along: np.ndarray, left: np.ndarray) -> np.ndarray:
        return np.concatenate([a * along + c * left, np.full((len(along), 1), u)], axis=1)

    pl = pc + clr + off(-0.06, 0.0, 0.04, along_t, left_t)
    truth = {"lander": bud.Truth(tt + t0_unix, pl, vc), "carrier": bud.Truth(tt + t0_unix, pc, vc)}
    ps, _ = _circle(ts)
    a_s = np.stack([-np.sin(OMEGA * ts), np.cos(OMEGA * ts)], axis=1)
    l_s = np.stack([-a_s[:, 1], a_s[:, 0]], axis=1)
    lander_s = ps + clr + off(-0.06, 0.0, 0.04, a_s, l_s)
    est = lander_s + off(0.01, 0.0, 0.0, a_s, l_s)
    ref = est + off(0.05, 0.0, -0.04, a_s, l_s)
    pad = ps + off(0.0, 0.02, 0.0, a_s, l_s)
    report = {
        "t0_unix_s": t0_unix,
        "mission": [{"to": "REHEARSE", "t_s": 4.0}, {"to": "CLIMB_AWAY", "t_s": 10.0}],
    }
    trace = {
        "t_s": ts.tolist(),
        "pos_enu_m": est.tolist(),
        "ref_enu_m": ref.tolist(),
        "carrier_enu_m": pad.tolist(),
    }
    b = bud.rehearsal_budget(report, trace, truth)
    assert b.window_s == pytest.approx(5.0)
    assert b.samples == pytest.approx(5.0 / 0.033, abs=2)
    expect = {  # (along, cross, up) means
        "truth": (-0.06, 0.0, 0.04),
        "lander_estimate": (-0.01, 0.0, 0.0),
        "tracking": (-0.05, 0.0, 0.04),
        "reference": (0.0, -0.02, 0.0),
        "carrier_estimate": (0.0, 0.02, 0.0),
    }
    for name, (a, c, u) in expect.items():
        term = getattr(b, name)
        got = (term.along_mean, term.cross_mean, term.up_mean)
        assert got == pytest.approx((a, c, u), abs=2e-3), (name, got)
        assert max(term.along_std, term.cross_std, term.up_std) < 2e-3, (name, term)
    with pytest.raises(ValueError, match="REHEARSE"):
        bud.rehearsal_budget({"t0_unix_s": 0.0, "mission": []}, trace, truth)


def test_the_recorded_px4_rehearsal_budget() -> None:
    """On the genuine-PX4 recording: the budget's station keeping on truth is the harness's own
    figure for that flight (computed live from the same truth), its terms add up to it, and PX4
    EKF2's position and velocity errors are coupled (what the mock's independent draws lack)."""
    prefix = str(DATA / "px4_sih_rehearsal")
    b = bud.budget(
        Path(prefix + ".tlog"),
        Path(prefix + "_truth.csv"),
        Path(prefix + ".report.json"),
        Path(prefix + ".trace.json"),
    )
    judged = json.loads(Path(prefix + ".result.json").read_text())["rehearsal_truth_rms_m"]
    r = b["rehearsal"]
    assert r["truth"]["rms"] == pytest.approx(judged, abs=0.005)
    for k in ("along_mean", "cross_mean", "up_mean"):
        parts = sum(r[n][k] for n in ("lander_estimate", "tracking", "reference", "carrier_estimate"))
        assert parts == pytest.approx(r["truth"][k], abs=1e-9), k
    for name in ("lander", "carrier"):
        e = b["estimate_errors"][name]
        assert e["samples"] > 300 and abs(e["shift_s"]) < 0.15, e
        assert max(e["pos_rms_m"]) < 0.1 and max(e["vel_rms_mps"]) < 0.15, e
    assert all(0.4 < c < 0.95 for c in b["estimate_errors"]["lander"]["coupling"])
    assert b["px4_hold_wander_m"] is not None and 0.0 < b["px4_hold_wander_m"] < 0.2


def test_budget_cli_names_what_is_missing(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert bud.main([str(tmp_path)]) == 2
    assert "service.tlog" in capsys.readouterr().err
    out = tmp_path / "b.json"
    assert bud.main(["--prefix", str(DATA / "px4_sih_rehearsal"), "--json", str(out)]) == 0
    text = capsys.readouterr().out
    assert "rehearsal, " in text and "coupling" in text
    assert set(json.loads(out.read_text())) == {"estimate_errors", "px4_hold_wander_m", "rehearsal"}
