"""The ``px4-sih-ekf`` profile's external-vision errors against what PX4 EKF2 delivered in flight.

``sitl_tests/data/px4_sih_static_landing.tlog`` is a landing the service flew on genuine PX4 SIH
with both EKFs on mocap-grade vision; ``_truth.csv`` is SIH's truth of the same run (unix stamps
that line up with the tlog's). PX4's LOCAL_POSITION_NED of the flying lander minus truth is the
estimate error the service flew with; the profile must reproduce its size (within 40 %), and the
default ``px4-sih`` profile's vision (the mocap alone) is shown to be kinder than that.
"""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np
from pymavlink import mavutil

from mav_link.mock.profile import EstimatorSpec, load_profile

DATA = Path(__file__).resolve().parents[2] / "sitl_tests" / "data"
NAME = "px4_sih_static_landing"


def _flight_errors() -> tuple[np.ndarray, np.ndarray]:
    """(N, 3) position and velocity errors (NED, m and m/s) of the lander while it flew."""
    m = mavutil.mavlink_connection(str(DATA / f"{NAME}.tlog"), dialect="common")
    est = []
    try:
        while (x := m.recv_match(type="LOCAL_POSITION_NED", blocking=False)) is not None:
            if x.get_srcSystem() == 1:
                est.append((x._timestamp, x.x, x.y, x.z, x.vx, x.vy, x.vz))
    finally:
        m.close()  # its file (an unclosed one is a ResourceWarning, an error in this suite)
    e = np.array(est)
    with (DATA / f"{NAME}_truth.csv").open() as f:
        rows = [r for r in csv.DictReader(f) if r["vehicle"] == "lander"]
    keys = ("t_unix_s", "n_m", "e_m", "d_m", "vn_mps", "ve_mps", "vd_mps")
    t = np.array([[float(r[k]) for k in keys] for r in rows])
    e = e[(e[:, 0] > t[0, 0]) & (e[:, 0] < t[-1, 0])]
    tr = np.stack([np.interp(e[:, 0], t[:, 0], t[:, k]) for k in range(1, 7)], axis=1)
    flying = -tr[:, 2] > 0.3  # off the ground (the lander's ground is d = 0 on truth)
    err = e[flying, 1:7] - tr[flying]
    assert flying.sum() > 150, "the log holds the flight"
    return err[:, 0:3], err[:, 3:6]


def _per_axis_std(spec: EstimatorSpec) -> tuple[np.ndarray, np.ndarray]:
    """(horizontal, vertical) per-axis std of position and velocity error the mock draws."""
    pos = np.hypot(np.array(spec.pos_bias_m), np.array(spec.pos_noise_m))
    vel = np.hypot(np.array(spec.vel_bias_mps), np.array(spec.vel_noise_mps))
    return pos, vel


def test_px4_sih_ekf_vision_errors_are_those_px4_flew_with() -> None:
    dp, dv = _flight_errors()
    meas_pos = np.array([np.sqrt(np.mean(dp[:, 0:2] ** 2)), np.sqrt(np.mean(dp[:, 2] ** 2))])
    meas_vel = np.array([np.sqrt(np.mean(dv[:, 0:2] ** 2)), np.sqrt(np.mean(dv[:, 2] ** 2))])
    # measured on this log: position 1.9 / 1.7 cm, velocity 5.3 / 5.0 cm/s (horizontal / vertical)
    assert 0.01 < meas_pos[0] < 0.04 and 0.03 < meas_vel[0] < 0.09, (meas_pos, meas_vel)
    spec = load_profile("px4-sih-ekf").vision
    pos, vel = _per_axis_std(spec)
    for name, mock, px4 in (("position", pos, meas_pos), ("velocity", vel, meas_vel)):
        ratio = mock / px4
        assert np.all((ratio > 0.6) & (ratio < 1.4)), (name, mock, px4)
    # the default profile's vision is the mocap alone: less than half of what PX4's EKF gave
    kind_pos, kind_vel = _per_axis_std(load_profile("px4-sih").vision)
    assert kind_pos[0] < 0.5 * meas_pos[0] and kind_vel[0] < 0.5 * meas_vel[0]
    # the rest of the profile is px4-sih's (physics, PX4's loops, land detector)
    a, b = load_profile("px4-sih-ekf"), load_profile("px4-sih")
    differ = [f for f in a.__dataclass_fields__ if getattr(a, f) != getattr(b, f)]
    assert differ == ["name", "description", "vision"], differ
