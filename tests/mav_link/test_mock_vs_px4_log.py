"""The mock against genuine PX4: replay a recorded companion's messages into the mock and compare
what it does with what PX4 SITL (SIH quadx) did in the same recording (sitl_tests/data/ORIGIN.md).

The companion's messages (system 1, component 191: SET_ATTITUDE_TARGET stream, COMMAND_LONG arm /
set mode) are fed to a :class:`MockWorld` at their recorded times. Compared: the COMMAND_ACKs
(command, result, count: PX4 sends two per DO_SET_MODE), the mode timeline (PX4's HEARTBEAT is
1 Hz, so its switch happened within the second before the HEARTBEAT that shows it), the open-loop
climb at thrust 0.6 and the attitude steps. Only the open-loop part of each log is replayed: the
recording companion closed its altitude loop on PX4's telemetry, which the mock cannot reproduce.

The airframe differs (SIH quadx vs the scenario's); the normalized-thrust interface makes the
climb depend on hover thrust, drag and motor lag only. SIH's translational drag is large: with
``drag_coeff_n_per_mps = 0.6`` (k = c/m = 0.88 /s, fitted to the recorded 2.2 m/s terminal climb)
the whole climb profile matches.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pytest

os.environ.setdefault("MAVLINK20", "1")
from pymavlink import mavutil
from pymavlink.dialects.v20 import common as m

from mav_link.mock.profile import load_profile
from mav_link.mock.px4_behaviour import MockConfig, MockWorld
from mav_link.mock.vehicle import Disturbances

DATA = Path(__file__).resolve().parents[2] / "sitl_tests" / "data"
SIH_LIKE = Disturbances(drag_coeff_n_per_mps=0.6, motor_time_constant_s=0.03)


@dataclass
class Recording:
    companion: list[tuple[float, Any]]  # (t, msg) sent by 1/191
    px4: list[tuple[float, Any]]  # (t, msg) sent by 1/1


def _read(name: str, until_s: float) -> Recording:
    path = DATA / name
    if not path.is_file():
        pytest.fail(f"recorded log missing: {path}")
    conn = mavutil.mavlink_connection(str(path), dialect="common", robust_parsing=True)
    rec = Recording([], [])
    t0: float | None = None
    while True:
        msg = conn.recv_match()
        if msg is None:
            break
        if msg.get_type() == "BAD_DATA":
            continue
        t0 = msg._timestamp if t0 is None else t0
        t = msg._timestamp - t0
        if t > until_s:
            break
        src = (msg.get_srcSystem(), msg.get_srcComponent())
        if src == (1, 191) and msg.get_type() in ("SET_ATTITUDE_TARGET", "COMMAND_LONG"):
            rec.companion.append((t, msg))
        elif src == (1, 1):
            rec.px4.append((t, msg))
    conn.close()
    return rec


def _replay(
    rec: Recording, until_s: float, profile: str | None = None
) -> tuple[MockWorld, list[tuple[float, Any]], dict[str, list[float]]]:
    if profile is None:
        w = MockWorld(MockConfig(disturbances=SIH_LIKE, start_on_ground=True))
    else:
        w = MockWorld(MockConfig(start_on_ground=True, profile=load_profile(profile)))
    out: list[tuple[float, Any]] = []
    # keep the run light: only HEARTBEAT / ACK / STATUSTEXT matter here (telemetry is tested elsewhere)
    tx = m.MAVLink(None, srcSystem=1, srcComponent=191)
    parser = m.MAVLink(None)
    for mid in (30, 31, 33, 32, 331, 74, 83, 245, 1, 242):
        c = m.MAVLink_command_long_message(1, 1, 511, 0, mid, -1, 0, 0, 0, 0, 0)
        w.handle(parser.parse_buffer(c.pack(tx))[0], 0.0)
    trace: dict[str, list[float]] = {"t": [], "z": [], "vz": [], "pitch": []}
    events = list(rec.companion)
    i = 0
    t = 0.0
    while t < until_s:
        t = min(until_s, t + 0.01)
        while i < len(events) and events[i][0] <= t:
            te, msg = events[i]
            out += [(te, o.msg) for o in w.handle(msg, te)]
            i += 1
        out += [(t, o.msg) for o in w.advance(t) if o.src_system == 1]
        x = w.vehicle.true_state
        trace["t"].append(w.t_s)
        trace["z"].append(x[2])
        trace["vz"].append(x[5])
        qw, qx, qy, qz = x[6:10]
        # planner FLU/ENU pitch about body y (left): PX4 FRD pitch = minus this
        trace["pitch"].append(math.asin(max(-1.0, min(1.0, 2 * (qw * qy - qz * qx)))))
    return w, out, trace


def _acks(msgs: list[tuple[float, Any]], until_s: float) -> list[tuple[int, int]]:
    return [
        (x.command, x.result)
        for t, x in msgs
        if x.get_type() == "COMMAND_ACK" and t <= until_s and x.command in (400, 176)
    ]


def _mode_changes(px4: list[tuple[float, Any]]) -> list[tuple[float, int, int]]:
    """(t, custom_mode, base_mode) at each change of PX4's own HEARTBEAT."""
    out: list[tuple[float, int, int]] = []
    for t, x in px4:
        if x.get_type() == "HEARTBEAT" and (not out or (x.custom_mode, x.base_mode) != out[-1][1:]):
            out.append((t, x.custom_mode, x.base_mode))
    return out


def test_offboard_attitude_log_acks_modes_climb_and_attitude_match_px4() -> None:
    until = 16.0
    rec = _read("px4_sih_offboard_attitude.tlog", until)
    _, out, tr = _replay(rec, until)
    # same ACKs for the same commands: arm accepted, DO_SET_MODE accepted twice
    assert _acks(out, until) == _acks(rec.px4, until) == [(400, 0), (176, 0), (176, 0)]
    # the same HEARTBEAT mode/base-mode sequence (29 -> 157 -> 145), each switch inside the second
    # before PX4's HEARTBEAT showed it
    rec_changes = _mode_changes(rec.px4)
    mock_changes = _mode_changes([(t, x) for t, x in out if x.get_type() == "HEARTBEAT"])
    assert [c[1:] for c in mock_changes] == [c[1:] for c in rec_changes]
    # climb at thrust 0.6 from the ground, 4.12 s .. 7.12 s. PX4's lift-off takes ~0.3 s longer
    # (its ground/land-detector transient is not modelled) and its EKF altitude drifts ~0.2 m on
    # the ground, so compare climb rates once airborne and the height gained from 5 s to 7 s.
    rec_lpn = [(t, -x.z, -x.vz) for t, x in rec.px4 if x.get_type() == "LOCAL_POSITION_NED"]
    tt = np.array(tr["t"])

    def mock_at(t_chk: float) -> tuple[float, float]:
        k = int(np.argmin(np.abs(tt - t_chk)))
        return tr["z"][k], tr["vz"][k]

    def px4_at(t_chk: float) -> tuple[float, float]:
        _, zr, vzr = min(rec_lpn, key=lambda r: abs(r[0] - t_chk))
        return zr, vzr

    for t_chk in (5.0, 5.5, 6.0, 6.5, 7.0):
        assert mock_at(t_chk)[1] == pytest.approx(px4_at(t_chk)[1], abs=0.2), t_chk
    gained_mock = mock_at(7.0)[0] - mock_at(5.0)[0]
    gained_px4 = px4_at(7.0)[0] - px4_at(5.0)[0]
    assert gained_px4 == pytest.approx(3.4, abs=0.1)  # what the recording says
    assert gained_mock == pytest.approx(gained_px4, abs=0.2)
    # pitch step 13-16 s (-7 deg commanded): PX4 and the mock both hold it
    rec_pitch = [(t, x.pitch) for t, x in rec.px4 if x.get_type() == "ATTITUDE" and 14.0 < t < 15.5]
    mock_pitch = [-p for t, p in zip(tr["t"], tr["pitch"], strict=True) if 14.0 < t < 15.5]
    assert math.degrees(float(np.mean([p for _, p in rec_pitch]))) == pytest.approx(-7.0, abs=0.5)
    assert float(np.mean(mock_pitch)) == pytest.approx(
        float(np.mean([p for _, p in rec_pitch])), abs=math.radians(0.5)
    )


def test_link_loss_log_failsafe_and_return_timeline_match_px4() -> None:
    until = 27.0
    rec = _read("px4_sih_link_loss.tlog", until)
    w, out, _ = _replay(rec, until)
    assert _acks(out, until) == _acks(rec.px4, until)
    rec_changes = _mode_changes(rec.px4)
    # PX4: LOITER -> (armed) -> OFFBOARD -> RTL (failsafe) -> OFFBOARD (setpoints back)
    assert [c[1] >> 16 & 0xFF for c in rec_changes] == [4, 4, 6, 4, 6]
    mode_events = [(t, text) for t, text in w.events if text.startswith("mode ")]
    to_rtl = [t for t, text in mode_events if "-> AUTO.RTL" in text]
    back = [t for t, text in mode_events if "RTL -> OFFBOARD" in text]
    assert len(to_rtl) == 1 and len(back) == 1
    hb_rtl = next(t for t, cm, _ in rec_changes if cm == (4 << 16 | 5 << 24))
    hb_back = next(t for t, cm, _ in rec_changes if cm == (6 << 16) and t > hb_rtl)
    # the mock's switch falls in the second before PX4's HEARTBEAT showed PX4's switch
    assert hb_rtl - 1.05 <= to_rtl[0] <= hb_rtl + 0.05
    assert hb_back - 1.05 <= back[0] <= hb_back + 0.05
    assert any(text == "STATUSTEXT 2: No offboard signal" for _, text in w.events)


def test_px4_sih_profile_flies_the_older_recording_like_px4_without_a_fitted_drag() -> None:
    """The px4-sih profile (SIH's own drag, mass and rotors: nothing fitted to this log) on the
    offboard-attitude log of another PX4 session: climb at thrust 0.6 and the -7 deg pitch step."""
    until = 16.0
    rec = _read("px4_sih_offboard_attitude.tlog", until)
    _, out, tr = _replay(rec, until, profile="px4-sih")
    assert _acks(out, until) == _acks(rec.px4, until)
    rec_lpn = [(t, -x.z, -x.vz) for t, x in rec.px4 if x.get_type() == "LOCAL_POSITION_NED"]
    tt = np.array(tr["t"])

    def mock_at(t_chk: float) -> tuple[float, float]:
        k = int(np.argmin(np.abs(tt - t_chk)))
        return tr["z"][k], tr["vz"][k]

    def px4_at(t_chk: float) -> tuple[float, float]:
        _, zr, vzr = min(rec_lpn, key=lambda r: abs(r[0] - t_chk))
        return zr, vzr

    for t_chk in (5.5, 6.0, 6.5, 7.0):  # climbing at thrust 0.6 (PX4's EKF velocity: +-0.2 m/s)
        assert mock_at(t_chk)[1] == pytest.approx(px4_at(t_chk)[1], abs=0.25), t_chk
    gained_mock = mock_at(7.0)[0] - mock_at(5.0)[0]
    gained_px4 = px4_at(7.0)[0] - px4_at(5.0)[0]
    assert gained_mock == pytest.approx(gained_px4, rel=0.1)
    rec_pitch = [x.pitch for t, x in rec.px4 if x.get_type() == "ATTITUDE" and 14.0 < t < 15.5]
    mock_pitch = [-p for t, p in zip(tr["t"], tr["pitch"], strict=True) if 14.0 < t < 15.5]
    assert float(np.mean(mock_pitch)) == pytest.approx(float(np.mean(rec_pitch)), abs=math.radians(0.5))
