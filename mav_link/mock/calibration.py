"""The open-loop step sequence of issue 10 and the figures measured on it (pure numerics).

:data:`STEPS` is what ``sitl_tests/record_px4_sih_steps.py`` flies on genuine PX4 SIH (after a
climb, from a hover at thrust 0.5, SET_ATTITUDE_TARGET type_mask 7 at 50 Hz). :func:`figures`
measures, from a vehicle's reported telemetry (PX4's ATTITUDE and LOCAL_POSITION_NED, or the
mock's) and the setpoints sent, the table of issue 10:

* ``roll_rise_10_s`` / ``roll_rise_90_s``: time from the +10 deg roll step's first setpoint until
  the reported roll (a 50 ms centred moving average) passes 1 deg / 9 deg (relative to the roll
  just before the step);
  ``roll_release_1deg_s``: from the release until it is back under 1 deg;
* ``tilt_speed_gained_mps``: horizontal speed change over the 1 s of the 10 deg pitch step;
* ``thrust_up_accel_mps2`` / ``thrust_down_accel_mps2``: least-squares slope of the vertical
  speed over the 1 s of +0.1 / -0.1 thrust, ``thrust_up_dv_mps`` / ``thrust_down_dv_mps`` its
  change over that second (magnitudes);
* ``hover_climb_mps``: mean vertical speed over the last 3 s of the thrust 0.500 hold.

Frames: roll/pitch in PX4's sense (FRD: roll right wing down, pitch nose up), vertical speed up.
"""

from __future__ import annotations

import copy
import os
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from mav_link import frames


@dataclass(frozen=True)
class Step:
    """One segment of the sequence: a level-yaw attitude (PX4 FRD degrees) and thrust held."""

    name: str
    duration_s: float
    roll_deg: float = 0.0
    pitch_deg: float = 0.0
    thrust: float = 0.5


STEPS: tuple[Step, ...] = (
    Step("climb", 2.5, thrust=0.62),
    Step("settle", 4.0),
    Step("roll_step", 1.5, roll_deg=10.0),
    Step("roll_release", 3.0),
    Step("tilt", 1.0, pitch_deg=-10.0),
    Step("tilt_release", 3.0),
    Step("thrust_up", 1.0, thrust=0.6),
    Step("after_up", 3.0),
    Step("thrust_down", 1.0, thrust=0.4),
    Step("after_down", 3.0),
    Step("hover_hold", 6.0, thrust=0.5),
)

FIGURE_NAMES = (
    "roll_rise_10_s",
    "roll_rise_90_s",
    "roll_release_1deg_s",
    "tilt_speed_gained_mps",
    "thrust_up_accel_mps2",
    "thrust_up_dv_mps",
    "thrust_down_accel_mps2",
    "thrust_down_dv_mps",
    "hover_climb_mps",
)


@dataclass(frozen=True)
class Trace:
    """Telemetry and setpoints on one clock (s).

    ``att_t`` (n,), ``roll_rad`` (n,): reported roll (FRD); ``vel_t`` (k,), ``vel_ned_mps`` (k, 3):
    reported local velocity (NED); ``sp_t`` (j,), ``sp_roll_rad``, ``sp_pitch_rad``, ``sp_thrust``
    (j,): the setpoints sent (FRD).
    """

    att_t: npt.NDArray[np.float64]
    roll_rad: npt.NDArray[np.float64]
    vel_t: npt.NDArray[np.float64]
    vel_ned_mps: npt.NDArray[np.float64]
    sp_t: npt.NDArray[np.float64]
    sp_roll_rad: npt.NDArray[np.float64]
    sp_pitch_rad: npt.NDArray[np.float64]
    sp_thrust: npt.NDArray[np.float64]


def _segments(tr: Trace) -> dict[str, tuple[float, float]]:
    """Start and end (s) of each step, found in the setpoints themselves (first and last setpoint
    of each run of equal setpoints that matches a step's attitude and thrust)."""
    deg = np.degrees
    key = np.stack(
        [np.round(deg(tr.sp_roll_rad), 1), np.round(deg(tr.sp_pitch_rad), 1), np.round(tr.sp_thrust, 3)], 1
    )
    runs: list[tuple[tuple[float, float, float], float, float]] = []
    for i in range(len(tr.sp_t)):
        k = (float(key[i, 0]), float(key[i, 1]), float(key[i, 2]))
        if runs and runs[-1][0] == k:
            runs[-1] = (k, runs[-1][1], float(tr.sp_t[i]))
        else:
            runs.append((k, float(tr.sp_t[i]), float(tr.sp_t[i])))
    out: dict[str, tuple[float, float]] = {}
    want = {
        "roll_step": (10.0, 0.0, 0.5),
        "tilt": (0.0, -10.0, 0.5),
        "thrust_up": (0.0, 0.0, 0.6),
        "thrust_down": (0.0, 0.0, 0.4),
    }
    for name, k in want.items():
        cands = [(a, b) for kk, a, b in runs if kk == k and b - a > 0.5]
        if not cands:
            raise ValueError(f"step {name!r} not found in the setpoints")
        out[name] = cands[0]
    # the last long run at thrust 0.5 level after thrust_down is the hold
    holds = [
        (a, b) for kk, a, b in runs if kk == (0.0, 0.0, 0.5) and a > out["thrust_down"][1] and b - a > 4.0
    ]
    if not holds:
        raise ValueError("the thrust 0.500 hold was not found in the setpoints")
    out["hover_hold"] = holds[0]
    return out


def _smooth(
    t: npt.NDArray[np.float64], y: npt.NDArray[np.float64], width_s: float
) -> npt.NDArray[np.float64]:
    """Centred moving average over ``width_s`` (threshold crossings of a noisy signal are then
    stable to a few ms; the same on both sides of a comparison)."""
    if t.size == 0:
        return y
    c = np.concatenate([[0.0], np.cumsum(y)])
    lo = np.searchsorted(t, t - width_s / 2, side="left")
    hi = np.searchsorted(t, t + width_s / 2, side="right")
    return np.asarray((c[hi] - c[lo]) / np.maximum(hi - lo, 1), dtype=np.float64)


def figures(tr: Trace) -> dict[str, float]:
    """The issue's figures (see the module docstring) from one recorded or simulated run."""
    seg = _segments(tr)
    a0, a1 = seg["roll_step"]
    roll = _smooth(tr.att_t, np.degrees(tr.roll_rad), 0.05)
    before = roll[(tr.att_t > a0 - 0.3) & (tr.att_t <= a0)]
    r0 = float(np.mean(before)) if before.size else 0.0
    after = (tr.att_t >= a0) & (tr.att_t <= a1 + 0.02)
    t_a, r_a = tr.att_t[after], roll[after] - r0
    rise10 = float(t_a[np.argmax(r_a >= 1.0)] - a0) if np.any(r_a >= 1.0) else float("nan")
    rise90 = float(t_a[np.argmax(r_a >= 9.0)] - a0) if np.any(r_a >= 9.0) else float("nan")
    rel_t0 = a1 + 0.02  # the first level setpoint follows the last step setpoint by one period
    rel = (tr.att_t >= rel_t0) & (tr.att_t <= rel_t0 + 3.0)
    t_r, r_r = tr.att_t[rel], roll[rel] - r0
    back = np.nonzero(np.abs(r_r) < 1.0)[0]
    release = float(t_r[back[0]] - rel_t0) if back.size else float("nan")

    def vel_at(t: float) -> npt.NDArray[np.float64]:
        return np.array([np.interp(t, tr.vel_t, tr.vel_ned_mps[:, i]) for i in range(3)])

    t0, t1 = seg["tilt"]
    t1 = t0 + 1.0
    dv_h = vel_at(t1)[0:2] - vel_at(t0)[0:2]
    out = {
        "roll_rise_10_s": rise10,
        "roll_rise_90_s": rise90,
        "roll_release_1deg_s": release,
        "tilt_speed_gained_mps": float(np.hypot(*dv_h)),
    }
    for name in ("thrust_up", "thrust_down"):
        s0 = seg[name][0]
        s1 = s0 + 1.0
        w = (tr.vel_t >= s0) & (tr.vel_t <= s1)
        up = -tr.vel_ned_mps[w, 2]
        slope = float(np.polyfit(tr.vel_t[w] - s0, up, 1)[0])
        out[f"{name}_accel_mps2"] = abs(slope)
        out[f"{name}_dv_mps"] = abs(float(-vel_at(s1)[2] + vel_at(s0)[2]))
    h1 = seg["hover_hold"][1]
    w = (tr.vel_t >= h1 - 3.0) & (tr.vel_t <= h1)
    out["hover_climb_mps"] = float(np.mean(-tr.vel_ned_mps[w, 2]))
    return out


def trace_from_messages(msgs: Iterable[tuple[float, Any]], vehicle_sysid: int) -> Trace:
    """A :class:`Trace` from decoded MAVLink messages ``(t_s, msg)``: the vehicle's ATTITUDE and
    LOCAL_POSITION_NED (system ``vehicle_sysid``, component 1) and the SET_ATTITUDE_TARGET sent to it."""
    att_t: list[float] = []
    roll: list[float] = []
    vel_t: list[float] = []
    vel: list[list[float]] = []
    sp_t: list[float] = []
    sp_r: list[float] = []
    sp_p: list[float] = []
    sp_thr: list[float] = []
    for t, msg in msgs:
        typ = msg.get_type()
        src = (msg.get_srcSystem(), msg.get_srcComponent())
        if typ == "ATTITUDE" and src == (vehicle_sysid, 1):
            att_t.append(t)
            roll.append(float(msg.roll))
        elif typ == "LOCAL_POSITION_NED" and src == (vehicle_sysid, 1):
            vel_t.append(t)
            vel.append([float(msg.vx), float(msg.vy), float(msg.vz)])
        elif typ == "SET_ATTITUDE_TARGET" and int(msg.target_system) == vehicle_sysid:
            r, p, _ = frames.euler_from_quat_ned_frd(np.array([float(c) for c in msg.q]))
            sp_t.append(t)
            sp_r.append(r)
            sp_p.append(p)
            sp_thr.append(float(msg.thrust))
    f = np.asarray
    return Trace(
        f(att_t, dtype=float),
        f(roll, dtype=float),
        f(vel_t, dtype=float),
        f(vel, dtype=float).reshape(-1, 3),
        f(sp_t, dtype=float),
        f(sp_r, dtype=float),
        f(sp_p, dtype=float),
        f(sp_thr, dtype=float),
    )


# --- the mock against a recording (used by tests/mav_link/test_mock_calibration.py and the live test)

ATTITUDE_FIGURES = ("roll_rise_10_s", "roll_rise_90_s", "roll_release_1deg_s")
# SIH's gyro noise moves the slow end of a step by +-10 % from run to run: the mock's figures are
# the mean over three seeds (PX4's are one run)
SEEDS = (0, 1, 2)


def read_tlog(path: Path) -> list[tuple[float, Any]]:
    """Decoded messages with their Unix timestamps (s) from a .tlog (pymavlink, ``common``)."""
    os.environ.setdefault("MAVLINK20", "1")
    from pymavlink import mavutil

    if not path.is_file():
        raise FileNotFoundError(f"recorded log missing: {path}")
    conn = mavutil.mavlink_connection(str(path), dialect="common", robust_parsing=True)
    out = []
    while True:
        msg = conn.recv_match()
        if msg is None:
            break
        if msg.get_type() != "BAD_DATA":
            out.append((float(msg._timestamp), msg))
    conn.close()
    return out


def truth_trace(truth: list[tuple[float, Any]], sp_from: Trace) -> Trace:
    """SIH's ground truth as a Trace, with the setpoints of the onboard log (same Unix clock)."""
    hs = [x for _, x in truth if x.get_type() == "HIL_STATE_QUATERNION"]
    t = np.array([tt for tt, x in truth if x.get_type() == "HIL_STATE_QUATERNION"])
    roll = np.array([frames.euler_from_quat_ned_frd(np.array(x.attitude_quaternion))[0] for x in hs])
    vel = np.array([[x.vx / 100.0, x.vy / 100.0, x.vz / 100.0] for x in hs])
    return Trace(t, roll, t, vel, sp_from.sp_t, sp_from.sp_roll_rad, sp_from.sp_pitch_rad, sp_from.sp_thrust)


def replay_into_mock(
    px4_msgs: list[tuple[float, Any]],
    vehicle_sysid: int,
    profile: str = "px4-sih",
    seed: int = 0,
    drag_n_per_mps: float = 0.0,
) -> tuple[Trace, Trace]:
    """Feed the companion's messages to a MockWorld with ``profile`` at their recorded times
    (retargeted to the mock's system 1); returns (the mock's reported telemetry, its true state)
    as Traces. ``drag_n_per_mps`` is the ideal profile's drag (``--drag``; a sih profile has its
    own); the ideal profile flies with ``avc-lander mock``'s default 30 ms motor lag."""
    from pymavlink.dialects.v20 import common as m

    from mav_link.mock.profile import load_profile
    from mav_link.mock.px4_behaviour import MockConfig, MockWorld
    from mav_link.mock.vehicle import Disturbances

    prof = load_profile(profile)
    w = MockWorld(
        MockConfig(
            disturbances=Disturbances(
                drag_coeff_n_per_mps=drag_n_per_mps,
                motor_time_constant_s=0.0 if prof.vehicle_model == "sih" else 0.03,
            ),
            start_on_ground=True,
            profile=prof,
            hover_thrust_normalized=prof.hover_thrust or 0.5,
            seed=seed,
        )
    )
    tx = m.MAVLink(None, srcSystem=1, srcComponent=191)
    parser = m.MAVLink(None)
    for mid in (31, 33, 331, 74, 83, 245, 1, 242, 0, 8, 380, 411, 436):  # keep ATTITUDE, LOCAL_POSITION_NED
        c = m.MAVLink_command_long_message(1, 1, 511, 0, mid, -1, 0, 0, 0, 0, 0)
        w.handle(parser.parse_buffer(c.pack(tx))[0], 0.0)
    comp = [
        (t, x)
        for t, x in px4_msgs
        if (x.get_srcSystem(), x.get_srcComponent()) == (vehicle_sysid, 191)
        and x.get_type() in ("SET_ATTITUDE_TARGET", "COMMAND_LONG")
    ]
    t0 = comp[0][0] - 1.0
    # the step sequence ends where the open-loop descent (thrust 0.46) begins
    t_desc = next(t for t, x in comp if x.get_type() == "SET_ATTITUDE_TARGET" and abs(x.thrust - 0.46) < 1e-6)
    att_t, roll, vel_t, vel = [], [], [], []
    tt, troll, tvel = [], [], []
    sp: list[tuple[float, Any]] = []
    i = 0
    t_end = t_desc - t0
    t = 0.0
    while t < t_end:
        t = min(t_end, t + 0.01)
        while i < len(comp) and comp[i][0] - t0 <= t:
            te, x = comp[i]
            x = copy.copy(x)  # retarget a copy: the caller's messages stay as recorded
            x.target_system = 1
            w.handle(x, te - t0)
            if x.get_type() == "SET_ATTITUDE_TARGET":
                sp.append((te - t0, x))
            i += 1
        for o in w.advance(t):
            if o.src_system != 1:
                continue
            if o.msg.get_type() == "ATTITUDE":
                att_t.append(w.t_s)
                roll.append(float(o.msg.roll))
            elif o.msg.get_type() == "LOCAL_POSITION_NED":
                vel_t.append(w.t_s)
                vel.append([float(o.msg.vx), float(o.msg.vy), float(o.msg.vz)])
        x_true = w.vehicle.true_state
        v = frames.enu_to_ned(x_true[3:6])
        tt.append(w.t_s)
        troll.append(frames.euler_from_quat_ned_frd(frames.quat_enu_flu_to_ned_frd(x_true[6:10]))[0])
        tvel.append(v)
    sp_tr = trace_from_messages(sp, 1)
    rep = Trace(
        np.array(att_t),
        np.array(roll),
        np.array(vel_t),
        np.array(vel).reshape(-1, 3),
        sp_tr.sp_t,
        sp_tr.sp_roll_rad,
        sp_tr.sp_pitch_rad,
        sp_tr.sp_thrust,
    )
    true = Trace(
        np.array(tt),
        np.array(troll),
        np.array(tt),
        np.array(tvel),
        sp_tr.sp_t,
        sp_tr.sp_roll_rad,
        sp_tr.sp_pitch_rad,
        sp_tr.sp_thrust,
    )
    return rep, true


def compare(
    px4_msgs: list[tuple[float, Any]], truth_msgs: list[tuple[float, Any]], sysid: int
) -> dict[str, tuple[float, float]]:
    """{figure: (PX4 SIH, mock px4-sih)} on the signals the module docstring names."""
    px4_rep = trace_from_messages(px4_msgs, sysid)
    px4_true = truth_trace(truth_msgs, px4_rep)
    f_px4_rep, f_px4_true = figures(px4_rep), figures(px4_true)
    runs = [replay_into_mock(px4_msgs, sysid, seed=seed) for seed in SEEDS]
    f_mock_rep = {k: float(np.mean([figures(r)[k] for r, _ in runs])) for k in FIGURE_NAMES}
    f_mock_true = {k: float(np.mean([figures(t)[k] for _, t in runs])) for k in FIGURE_NAMES}
    return {
        k: ((f_px4_rep[k], f_mock_rep[k]) if k in ATTITUDE_FIGURES else (f_px4_true[k], f_mock_true[k]))
        for k in FIGURE_NAMES
    }
