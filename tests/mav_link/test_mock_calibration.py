"""Calibration of the ``px4-sih`` profile against genuine PX4 SIH (issue 10's table, each within 20 %).

The recording ``sitl_tests/data/px4_sih_steps.tlog`` (origin in ``sitl_tests/data/ORIGIN.md``;
made by ``sitl_tests/record_px4_sih_steps.py``) holds what a companion sent to PX4 SIH on its
onboard link (arm, OFFBOARD, SET_ATTITUDE_TARGET type_mask 7 at 50 Hz: climb, hover at thrust 0.5,
+10 deg roll step, 10 deg pitch for 1 s, +-0.1 thrust for 1 s, thrust 0.500 held) and what PX4
answered; ``px4_sih_steps_truth.tlog`` SIH's ground truth (HIL_STATE_QUATERNION, 25 Hz) of the
same run. The same companion messages (up to the end of the steps), at their recorded times, are
fed to a MockWorld with the ``px4-sih`` profile, and :func:`mav_link.mock.calibration.figures`
measures both.

Which signal each figure is measured on, on both sides alike: the attitude figures on the reported
ATTITUDE (100 Hz; SIH's truth comes at 25 Hz only, too coarse for a 0.1 s rise), the velocity
figures on the true velocity (PX4's EKF velocity carries a bias of its own: it reported a 0.25 m/s
climb at thrust 0.5 where SIH's truth climbed 0.18 m/s, and the mock draws its own bias).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from mav_link.mock.calibration import compare, read_tlog

DATA = Path(__file__).resolve().parents[2] / "sitl_tests" / "data"


@pytest.mark.slow
def test_px4_sih_profile_reproduces_the_recorded_step_responses_within_20_percent() -> None:
    px4 = read_tlog(DATA / "px4_sih_steps.tlog")
    truth = read_tlog(DATA / "px4_sih_steps_truth.tlog")
    sysid = next(
        x.get_srcSystem() for _, x in px4 if x.get_type() == "HEARTBEAT" and x.get_srcComponent() == 1
    )
    table = compare(px4, truth, sysid)
    lines = [f"{k}: PX4 {a:.3f}  mock {b:.3f}" for k, (a, b) in table.items()]
    for k, (px4_v, mock_v) in table.items():
        assert np.isfinite(px4_v) and px4_v > 0, (k, lines)
        assert mock_v == pytest.approx(px4_v, rel=0.2), (k, "\n".join(lines))
