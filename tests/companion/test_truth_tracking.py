"""companion.status.truth_tracking_rmse / truth_block: the tracking RMSE against a truth recorded
by another process on the same clock (the demo's mock), against analytic cases."""

from __future__ import annotations

import math

import numpy as np
import pytest

from companion.status import truth_block, truth_line, truth_tracking_rmse
from mav_link.mock.truth import TruthRecorder


def _line(t: np.ndarray) -> np.ndarray:
    """A straight flight at (1, -2, 0.5) m/s from (3, 4, 5) m: linear interpolation is exact on it."""
    return np.array([3.0, 4.0, 5.0]) + np.outer(t, [1.0, -2.0, 0.5])


def test_a_constant_offset_is_the_rmse_whatever_the_sampling() -> None:
    truth_t = np.arange(100.0, 110.0, 0.01)  # the mock's 100 Hz
    track_t = np.arange(101.003, 108.0, 0.02)  # the service's ticks, between the truth's samples
    offset = np.array([0.03, 0.0, -0.04])  # 5 cm off the reference
    ref = _line(track_t) - offset
    rmse = truth_tracking_rmse(list(track_t), ref.tolist(), list(truth_t), _line(truth_t).tolist())
    assert rmse == pytest.approx(0.05, abs=1e-9)


def test_a_clock_offset_shows_as_speed_times_offset() -> None:
    """The clocks must agree: a truth stamped 20 ms late reads |v| x 20 ms of error."""
    truth_t = np.arange(0.0, 10.0, 0.01)
    track_t = np.arange(1.0, 9.0, 0.02)
    rmse = truth_tracking_rmse(
        list(track_t), _line(track_t).tolist(), list(truth_t + 0.02), _line(truth_t).tolist()
    )
    assert rmse == pytest.approx(math.sqrt(1 + 4 + 0.25) * 0.02, rel=1e-9)


def test_samples_outside_the_truth_are_left_out_and_none_without_any() -> None:
    truth_t = np.arange(5.0, 6.0, 0.01)
    track_t = np.array([1.0, 5.5, 9.0])
    ref = _line(track_t)
    ref[[0, 2]] += 100.0  # would dominate if they counted
    assert truth_tracking_rmse(list(track_t), ref.tolist(), list(truth_t), _line(truth_t).tolist()) == (
        pytest.approx(0.0, abs=1e-12)
    )
    assert truth_tracking_rmse([1.0], [[0.0, 0.0, 0.0]], list(truth_t), _line(truth_t).tolist()) is None
    assert truth_tracking_rmse([], [], list(truth_t), _line(truth_t).tolist()) is None
    assert truth_tracking_rmse([5.5], [[0.0, 0.0, 0.0]], [5.0], [[0.0, 0.0, 0.0]]) is None


class _World:
    crashed, crash_reason, touchdown = False, "", True
    touchdown_speed_mps, max_ground_impact_mps = 0.21, 0.0


def test_the_recorder_keeps_its_period_and_bound_and_the_block_has_the_sims_keys() -> None:
    rec = TruthRecorder(period_s=0.01, max_samples=50)
    for k in range(500):  # the server's 2 ms loop, 1 s
        t = 0.002 * k
        rec.sample(t, _line(np.array([t]))[0])
    assert len(rec.t_monotonic_s) == 50 and np.all(np.diff(rec.t_monotonic_s) >= 0.01 - 1e-12)
    doc = rec.document(_World())
    track_t = [0.1, 0.2, 0.3]
    block = truth_block(
        {"track_t_monotonic_s": track_t, "track_ref_enu_m": _line(np.array(track_t)).tolist()}, doc
    )
    sim_keys = {"crashed", "crash_reason", "touchdown", "touchdown_speed_mps", "max_ground_impact_mps"}
    sim_keys |= {"tracking_rmse_m", "closest_above_pad_m", "rehearsal_rms_m"}
    assert set(block) == sim_keys
    assert block["touchdown"] is True and block["tracking_rmse_m"] == pytest.approx(0.0, abs=1e-12)
    assert truth_block({}, doc)["tracking_rmse_m"] is None  # a trace of an older service: no samples


def test_the_truth_line_says_the_crash_and_its_reason_or_none() -> None:
    ok = {"touchdown": True, "crashed": False, "crash_reason": "", "tracking_rmse_m": 0.0289}
    assert truth_line(ok) == (
        "truth (the mock's): touchdown yes, no crash; tracking RMSE against the true position 0.029 m"
    )
    bad = {
        "touchdown": False,
        "crashed": True,
        "crash_reason": "hit the deck at 1.2 m/s",
        "tracking_rmse_m": None,
    }
    assert truth_line(bad) == (
        "truth (the mock's): touchdown no, crashed (hit the deck at 1.2 m/s); tracking RMSE against "
        "the true position - m"
    )
