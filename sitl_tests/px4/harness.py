"""A harness for the service against genuine PX4 SITL (SIH): two PX4 instances, ground truth, GCS.

Layout (PX4's own SITL ports, measured; ../shared/PX4-SITL.md):

| instance | role    | sysid | onboard link (the service) | GCS link (this harness) | SIH truth in |
|----------|---------|-------|----------------------------|-------------------------|--------------|
| 0        | lander  | 1     | PX4 14580 -> 127.0.0.1:14540 | PX4 18570 -> :14550   | :19410       |
| 1        | carrier | 2     | PX4 14581 -> 127.0.0.1:14541 | PX4 18571 -> :14550   | :19411       |

The harness drives the vehicles only through their GCS links (never the onboard link: PX4 replies to
the last sender there, so a second sender would steal the service's stream), reads SIH's ground
truth (HIL_STATE_QUATERNION on the sihsim link, 25 Hz), and judges a landing on that truth, never on
PX4's estimate. Frames: truth is kept as NED metres relative to the lander's SIH home (the one frame
both vehicles share), named ``*_ned_m``.

Ports are PX4's fixed ones, so one harness runs at a time on a machine. Everything is on loopback.
Run one case by hand: ``python sitl_tests/px4/harness.py static --build PX4/build/px4_sitl_default``.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import os
import shutil
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

os.environ.setdefault("MAVLINK20", "1")

from pymavlink.dialects.v20 import common as mavlink2

REPO = Path(__file__).resolve().parents[2]
HERE = Path(__file__).resolve().parent
GCS_PORT = 14550
LANDER, CARRIER = 0, 1
SIH_LAT0_DEG, SIH_LON0_DEG, SIH_H0_M = 47.397742, 8.545594, 489.4  # SIH_LOC_* defaults
EARTH_R_M = 6_371_000.0  # only for placing the carrier's home; truth conversion uses pymap3d

# PX4 custom modes (main << 16 | sub << 24) and MAV_CMDs used here
PX4_MAIN_AUTO, PX4_MAIN_OFFBOARD = 4, 6
PX4_SUB_LOITER, PX4_SUB_LAND = 3, 6
MAV_CMD_DO_SET_MODE, MAV_CMD_ARM = 176, 400


def px4_build_dir() -> Path | None:
    """The build named by ``AVC_PX4_BUILD`` (a ``px4_sitl_default`` folder), or None."""
    name = os.environ.get("AVC_PX4_BUILD")
    if not name:
        return None
    p = Path(name).expanduser().resolve()
    return p if (p / "bin" / "px4").is_file() else None


@dataclass
class Truth:
    """One SIH ground-truth sample: NED metres/m/s relative to the lander's home; q NED->FRD wxyz."""

    t_s: float
    pos_ned_m: tuple[float, float, float]
    vel_ned_mps: tuple[float, float, float]
    q_wxyz: tuple[float, float, float, float]

    @property
    def tilt_deg(self) -> float:
        _w, x, y, _z = self.q_wxyz
        return math.degrees(math.acos(max(-1.0, min(1.0, 1.0 - 2.0 * (x * x + y * y)))))


@dataclass
class VehicleView:
    """What PX4 tells the GCS about one vehicle (latest values)."""

    armed: bool = False
    custom_mode: int = 0
    landed_state: int = 0
    statustexts: list[tuple[float, int, str]] = field(default_factory=list)
    acks: list[tuple[float, int, int]] = field(default_factory=list)  # (t, command, result)
    heartbeat_s: float = -math.inf
    local_ned_m: tuple[float, float, float] | None = None
    modes: list[tuple[float, int, int, bool]] = field(default_factory=list)  # (t, main, sub, armed) changes

    @property
    def main_mode(self) -> int:
        return (self.custom_mode >> 16) & 0xFF

    @property
    def sub_mode(self) -> int:
        return (self.custom_mode >> 24) & 0xFF


class Px4Instance:
    """One ``px4`` process (SIH quadx) in a rootfs of its own, parameters through PX4_PARAM_* env."""

    def __init__(self, build: Path, instance: int, rootfs: Path, params: dict[str, float | int]) -> None:
        self.build, self.instance, self.rootfs = build, instance, rootfs
        shutil.rmtree(rootfs, ignore_errors=True)  # fresh parameters and dataman every time
        rootfs.mkdir(parents=True)
        env = dict(os.environ, PX4_SIM_MODEL="sihsim_quadx", PX4_SIMULATOR="sihsim", HEADLESS="1")
        env.update({f"PX4_PARAM_{k}": str(v) for k, v in params.items()})
        self.log_path = rootfs / "px4.log"
        self._log = self.log_path.open("w")
        self.proc = subprocess.Popen(
            [str(build / "bin" / "px4"), "-d", "-i", str(instance), str(build / "etc"), "-w", str(rootfs)],
            cwd=rootfs,
            env=env,
            stdin=subprocess.DEVNULL,
            stdout=self._log,
            stderr=subprocess.STDOUT,
            start_new_session=True,
        )

    def stop(self) -> None:
        for sig, wait_s in ((signal.SIGINT, 5.0), (signal.SIGKILL, 5.0)):
            if self.proc.poll() is not None:
                break
            with contextlib.suppress(ProcessLookupError):
                os.killpg(self.proc.pid, sig)
            with contextlib.suppress(subprocess.TimeoutExpired):
                self.proc.wait(wait_s)
        self._log.close()


class Gcs:
    """A ground station on :14550 for both instances (system 255, component 190), plus SIH truth."""

    def __init__(
        self, home_lat_deg: float, home_lon_deg: float, home_alt_m: float, vision_seed: int | None = None
    ) -> None:
        import numpy as np
        import pymap3d

        self._geo = pymap3d
        # mocap-grade external vision: truth + noise as ODOMETRY into each PX4 (None: GPS only)
        self.vision = vision_seed is not None
        self._rng = np.random.default_rng(vision_seed if vision_seed is not None else 0)
        self._tx_lock = threading.Lock()
        self.vision_sent = {LANDER: 0, CARRIER: 0}
        self.home = (home_lat_deg, home_lon_deg, home_alt_m)
        self.mav = mavlink2.MAVLink(None, srcSystem=255, srcComponent=190)
        self.mav.robust_parsing = True
        self.view = {LANDER: VehicleView(), CARRIER: VehicleView()}
        self.truth: dict[int, list[Truth]] = {LANDER: [], CARRIER: []}
        self._t0 = time.monotonic()
        self._stop = threading.Event()
        self._socks: list[tuple[socket.socket, int | None]] = []
        gcs = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        gcs.bind(("127.0.0.1", GCS_PORT))
        self._gcs = gcs
        self._socks.append((gcs, None))
        for inst in (LANDER, CARRIER):
            s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            s.bind(("127.0.0.1", 19410 + inst))
            self._socks.append((s, inst))
        self._threads = [threading.Thread(target=self._rx, args=sp, daemon=True) for sp in self._socks]
        for th in self._threads:
            th.start()

    def now(self) -> float:
        return time.monotonic() - self._t0

    def close(self) -> None:
        self._stop.set()
        for s, _ in self._socks:
            s.close()
        for th in self._threads:
            th.join(1.0)

    # ------------------------------------------------------------------ receive
    def _rx(self, sock: socket.socket, truth_of: int | None) -> None:
        parser = mavlink2.MAVLink(None)
        parser.robust_parsing = True
        sock.settimeout(0.2)
        while not self._stop.is_set():
            try:
                data = sock.recv(65535)
            except TimeoutError:
                continue
            except OSError:
                return
            for m in parser.parse_buffer(data) or []:
                self._on(m, truth_of)

    def _on(self, m: Any, truth_of: int | None) -> None:
        kind = m.get_type()
        t = self.now()
        if truth_of is not None:
            if kind == "HIL_STATE_QUATERNION":
                n, e, d = self._geo.geodetic2ned(m.lat * 1e-7, m.lon * 1e-7, m.alt * 1e-3, *self.home)
                q = tuple(float(v) for v in m.attitude_quaternion)
                tr = Truth(t, (n, e, d), (m.vx * 0.01, m.vy * 0.01, m.vz * 0.01), q)  # type: ignore[arg-type]
                self.truth[truth_of].append(tr)
                if self.vision:
                    self._send_vision(truth_of, tr, m.rollspeed, m.pitchspeed, m.yawspeed)
            return
        inst = m.get_srcSystem() - 1
        if inst not in self.view or m.get_srcComponent() != 1:
            return
        v = self.view[inst]
        if kind == "HEARTBEAT":
            v.armed = bool(m.base_mode & mavlink2.MAV_MODE_FLAG_SAFETY_ARMED)
            v.custom_mode = int(m.custom_mode)
            v.heartbeat_s = t
            now = (v.main_mode, v.sub_mode, v.armed)
            if not v.modes or v.modes[-1][1:] != now:
                v.modes.append((t, *now))
        elif kind == "EXTENDED_SYS_STATE":
            v.landed_state = int(m.landed_state)
        elif kind == "LOCAL_POSITION_NED":
            v.local_ned_m = (float(m.x), float(m.y), float(m.z))
        elif kind == "STATUSTEXT":
            v.statustexts.append((t, int(m.severity), str(m.text)))
        elif kind == "COMMAND_ACK":
            v.acks.append((t, int(m.command), int(m.result)))

    # ------------------------------------------------------------------ send
    def send(self, inst: int, msg: Any) -> None:
        with self._tx_lock:  # the truth threads send too (vision); pack() advances the sequence
            self._gcs.sendto(msg.pack(self.mav), ("127.0.0.1", 18570 + inst))

    def _send_vision(self, inst: int, tr: Truth, p: float, q: float, r: float) -> None:
        """ODOMETRY (331) as PX4 EKF2's external vision wants it (../shared/PX4-SITL.md): both
        frames LOCAL_NED in the common truth frame, estimator VISION, with velocity and covariances;
        noise 3 mm, 1 cm/s, 0.2 deg (a motion-capture system)."""
        rng = self._rng
        pos = [a + rng.normal(0.0, 0.003) for a in tr.pos_ned_m]
        vel = [a + rng.normal(0.0, 0.01) for a in tr.vel_ned_mps]
        dq = rng.normal(0.0, math.radians(0.2) / 2.0, 3)  # small rotation, body frame
        w, x, y, z = tr.q_wxyz
        qn = [
            w - x * dq[0] - y * dq[1] - z * dq[2],
            x + w * dq[0] + y * dq[2] - z * dq[1],
            y + w * dq[1] + z * dq[0] - x * dq[2],
            z + w * dq[2] + x * dq[1] - y * dq[0],
        ]
        nq = math.sqrt(sum(c * c for c in qn))
        qn = [c / nq for c in qn]
        pose_cov = [0.0] * 21
        vel_cov = [0.0] * 21
        for k in (0, 6, 11):  # x, y, z variances (upper-triangular 6x6, row-major)
            pose_cov[k] = 0.01**2
            vel_cov[k] = 0.02**2
        for k in (15, 18, 20):  # roll, pitch, yaw variances
            pose_cov[k] = 0.05**2
            vel_cov[k] = 0.05**2
        msg = mavlink2.MAVLink_odometry_message(
            int(time.monotonic() * 1e6),
            mavlink2.MAV_FRAME_LOCAL_NED,
            mavlink2.MAV_FRAME_LOCAL_NED,
            *pos,
            qn,
            *vel,
            p,
            q,
            r,
            pose_cov,
            vel_cov,
            0,
            mavlink2.MAV_ESTIMATOR_TYPE_VISION,
            100,
        )
        self.send(inst, msg)
        self.vision_sent[inst] += 1

    def heartbeat(self, inst: int) -> None:
        self.send(inst, mavlink2.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3))  # GCS, INVALID autopilot

    def command(self, inst: int, cmd: int, *params: float, timeout_s: float = 3.0) -> int:
        """COMMAND_LONG to PX4 until acknowledged; returns the MAV_RESULT (or -1 on no answer)."""
        p = [*params, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0][:7]
        v = self.view[inst]
        deadline = self.now() + timeout_s
        start = len(v.acks)
        while self.now() < deadline:
            self.send(inst, mavlink2.MAVLink_command_long_message(inst + 1, 1, cmd, 0, *p))
            end = self.now() + 0.5
            while self.now() < end:
                for _, c, res in v.acks[start:]:
                    if c == cmd:
                        return res
                time.sleep(0.02)
        return -1

    def set_mode(self, inst: int, main: int, sub: int = 0) -> int:
        return self.command(inst, MAV_CMD_DO_SET_MODE, 1.0, float(main), float(sub))

    def position_target(self, inst: int, pos_ned_local_m: tuple[float, float, float], yaw_rad: float) -> None:
        # type_mask: position only (+ yaw): ignore velocity, acceleration, yaw rate
        mask = 0b0000_1001_1111_1000
        n, e, d = pos_ned_local_m
        self.send(
            inst,
            mavlink2.MAVLink_set_position_target_local_ned_message(
                0, inst + 1, 1, mavlink2.MAV_FRAME_LOCAL_NED, mask, n, e, d, 0, 0, 0, 0, 0, 0, yaw_rad, 0
            ),
        )

    def position_velocity_target(
        self,
        inst: int,
        pos_ned_local_m: tuple[float, float, float],
        vel_ned_mps: tuple[float, float, float],
        yaw_rad: float,
    ) -> None:
        # type_mask: position, velocity and yaw (ignore acceleration, force, yaw rate)
        mask = 0b0000_1001_1100_0000
        self.send(
            inst,
            mavlink2.MAVLink_set_position_target_local_ned_message(
                0,
                inst + 1,
                1,
                mavlink2.MAV_FRAME_LOCAL_NED,
                mask,
                *pos_ned_local_m,
                *vel_ned_mps,
                0,
                0,
                0,
                yaw_rad,
                0,
            ),
        )

    def latest(self, inst: int) -> Truth | None:
        tr = self.truth[inst]
        return tr[-1] if tr else None

    def wait(
        self, cond: Callable[[], bool], timeout_s: float, what: str, tick: Callable[[], None] | None = None
    ) -> None:
        deadline = self.now() + timeout_s
        while self.now() < deadline:
            if tick is not None:
                tick()
            if cond():
                return
            time.sleep(0.05)
        raise TimeoutError(f"timed out after {timeout_s:.0f} s waiting for {what}")


# EKF2 on external vision alone (values measured to work with SIH: ../shared/PX4-SITL.md)
VISION_PARAMS: dict[str, float | int] = {
    "EKF2_EV_CTRL": 15,
    "EKF2_HGT_REF": 3,
    "EKF2_GPS_CTRL": 0,
    "EKF2_BARO_CTRL": 0,
    "EKF2_RNG_CTRL": 0,
    "EKF2_MAG_TYPE": 5,
    "EKF2_EV_NOISE_MD": 0,
    "EKF2_EVP_NOISE": 0.01,
    "EKF2_EVV_NOISE": 0.02,
    "EKF2_EVA_NOISE": 0.05,
    "EKF2_EV_DELAY": 5,
    "EKF2_ACC_NOISE": 1.0,
    "EKF2_GYR_NOISE": 0.1,
}


def carrier_home(east_m: float, north_m: float) -> tuple[float, float]:
    """SIH_LOC_LAT0/LON0 for a carrier home this far from the lander's (float32 grid ~0.4 m)."""
    lat = SIH_LAT0_DEG + math.degrees(north_m / EARTH_R_M)
    lon = SIH_LON0_DEG + math.degrees(east_m / (EARTH_R_M * math.cos(math.radians(SIH_LAT0_DEG))))
    return lat, lon


@dataclass
class Pair:
    gcs: Gcs
    lander: Px4Instance
    carrier: Px4Instance
    workdir: Path


@contextlib.contextmanager
def px4_pair(
    build: Path,
    workdir: Path,
    carrier_offset_en_m: tuple[float, float] = (3.0, 0.0),
    extra_params: dict[str, float | int] | None = None,
    vision: bool = False,
) -> Iterator[Pair]:
    """Start lander (instance 0) and carrier (instance 1, its home offset east/north) and a GCS.

    ``vision``: both EKFs fuse mocap-grade external vision in one common frame (and no GPS), as the
    paper flew; else each EKF has its own GPS-based origin (the field without mocap)."""
    lat, lon = carrier_home(*carrier_offset_en_m)
    common: dict[str, float | int] = {"COM_RC_IN_MODE": 1, "NAV_DLL_ACT": 0, **(extra_params or {})}
    if vision:
        common.update(VISION_PARAMS)
    gcs = Gcs(SIH_LAT0_DEG, SIH_LON0_DEG, SIH_H0_M, vision_seed=7 if vision else None)
    lander = carrier = None
    try:
        lander = Px4Instance(build, LANDER, workdir / "lander", common)
        carrier = Px4Instance(
            build, CARRIER, workdir / "carrier", {**common, "SIH_LOC_LAT0": lat, "SIH_LOC_LON0": lon}
        )
        for inst in (LANDER, CARRIER):
            v = gcs.view[inst]
            gcs.wait(
                lambda i=inst, v=v: gcs.latest(i) is not None and math.isfinite(v.heartbeat_s),  # type: ignore[misc]
                60.0,
                f"PX4 instance {inst} (heartbeat and SIH truth)",
                tick=lambda i=inst: gcs.heartbeat(i),  # type: ignore[misc]
            )
        if vision:  # one origin for both EKFs, altitude 0 (with the true altitude z came out 489 m off)
            for inst in (LANDER, CARRIER):
                origin = mavlink2.MAVLink_set_gps_global_origin_message(
                    inst + 1, int(SIH_LAT0_DEG * 1e7), int(SIH_LON0_DEG * 1e7), 0, 0
                )
                for _ in range(3):
                    gcs.send(inst, origin)
                    time.sleep(0.1)
        yield Pair(gcs, lander, carrier, workdir)
    finally:
        for p in (lander, carrier):
            if p is not None:
                p.stop()
        gcs.close()


def take_off_to(
    pair: Pair,
    inst: int,
    target_ned_m: tuple[float, float, float],
    settle_s: float = 3.0,
    hold: bool = True,
) -> tuple[float, float, float]:
    """Arm and fly ``inst`` to a truth-frame NED point in OFFBOARD position mode (GCS link), then
    hand it to PX4's HOLD (AUTO.LOITER), as a pilot would before starting the service (``hold``;
    else it is left in OFFBOARD, for a setpoint stream to take over within PX4's 1 s). Returns the
    EKF's local frame minus the truth frame (NED m) at rest, to place further setpoints."""
    g = pair.gcs
    # the local frame of each EKF is not the truth frame: offset by (local - truth) at rest
    g.wait(lambda: g.latest(inst) is not None, 10.0, "truth")
    _local_position(pair, inst)

    def offset() -> tuple[float, ...]:
        tr, lc = g.latest(inst), g.view[inst].local_ned_m
        assert tr is not None and lc is not None
        return tuple(a - b for a, b in zip(lc, tr.pos_ned_m, strict=True))

    # the EKF's first local positions may be far from where it settles (once seen: 654 m, which
    # the take-off then flew): wait until the offset holds still for 1 s (and, with external
    # vision in one shared frame, is small)
    last: list[tuple[float, ...]] = [offset()]
    t_check = [g.now() + 1.0]

    def settled() -> bool:
        if g.now() < t_check[0]:
            return False
        now, prev = offset(), last[0]
        last[0], t_check[0] = now, g.now() + 1.0
        still = math.dist(now, prev) < 0.05
        return still and (not g.vision or math.hypot(now[0], now[1]) < 1.0)

    g.wait(settled, 40.0, f"instance {inst}'s EKF to settle", tick=lambda: g.heartbeat(inst))
    off = offset()
    tgt_local = tuple(t + o for t, o in zip(target_ned_m, off, strict=True))

    def stream() -> None:
        g.heartbeat(inst)
        g.position_target(inst, tgt_local, 0.0)  # type: ignore[arg-type]

    t_end = g.now() + 1.5
    g.wait(lambda: g.now() > t_end, 3.0, "setpoint stream", tick=stream)
    deadline = g.now() + 60.0
    while g.now() < deadline:  # PX4 refuses to arm until its EKF and preflight checks are happy
        stream()
        if g.set_mode(inst, PX4_MAIN_OFFBOARD) == 0 and g.command(inst, MAV_CMD_ARM, 1.0) == 0:
            break
        time.sleep(1.0)
    else:
        raise TimeoutError(f"instance {inst} would not arm in OFFBOARD: {g.view[inst].statustexts[-5:]}")

    def there() -> bool:
        tr = g.latest(inst)
        if tr is None:
            return False
        return math.dist(tr.pos_ned_m, target_ned_m) < 0.3 and math.hypot(*tr.vel_ned_mps) < 0.2

    # 40 s was too short twice in 6 runs beside the service's start-up (EKF2 on external vision
    # first says "horizontal position unstable"); the message says where it was
    try:
        g.wait(there, 75.0, f"instance {inst} at {target_ned_m}", tick=stream)
    except TimeoutError as exc:
        tr = g.latest(inst)
        at = "no truth" if tr is None else f"truth {tuple(round(c, 2) for c in tr.pos_ned_m)}"
        raise TimeoutError(f"{exc} ({at}; {g.view[inst].statustexts[-3:]})") from None
    t_end = g.now() + settle_s
    g.wait(lambda: g.now() > t_end, settle_s + 1.0, "settle", tick=stream)
    if not hold:
        return off  # type: ignore[return-value]
    assert g.set_mode(inst, PX4_MAIN_AUTO, PX4_SUB_LOITER) == 0, "HOLD refused"
    # wait until the heartbeat says so: a case that waits for the service's OFFBOARD must not
    # mistake the take-off's OFFBOARD, still in the last heartbeat, for it (it killed the service
    # before it had engaged)
    v = g.view[inst]
    g.wait(
        lambda: v.main_mode == PX4_MAIN_AUTO and v.sub_mode == PX4_SUB_LOITER, 5.0, "HOLD in the heartbeat"
    )
    return off  # type: ignore[return-value]


def _local_position(pair: Pair, inst: int) -> tuple[float, float, float]:
    """PX4's own LOCAL_POSITION_NED for ``inst`` (its EKF frame), from the GCS link."""
    v = pair.gcs.view[inst]
    pair.gcs.wait(
        lambda: v.local_ned_m is not None,
        20.0,
        f"LOCAL_POSITION_NED from instance {inst}",
        tick=lambda: pair.gcs.heartbeat(inst),
    )
    assert v.local_ned_m is not None
    return v.local_ned_m


@dataclass
class LandingResult:
    """What happened, judged on SIH ground truth."""

    report: dict[str, Any]
    service_rc: int
    service_output: str
    touchdown_error_m: float | None  # horizontal distance lander - pad at the end, truth
    lander_height_above_pad_m: float | None
    lander_armed: bool
    lander_mode: tuple[int, int]
    max_tilt_deg: float
    impact_speed_mps: float | None  # fastest sink (truth) within 0.3 m of the ground, None if never there
    lander_statustexts: list[tuple[float, int, str]]
    tlog: Path
    lander_modes: list[tuple[float, int, int, bool]] = field(default_factory=list)  # from takeoff on
    fault_s: float | None = None  # when the case's fault was injected (harness clock)
    fault_result: int | None = None  # its MAV_RESULT, where it was a command
    # rehearsal: RMS of lander - (carrier + clearance up) on truth over the judged window (m),
    # that window (s), and the lowest truth height above the carrier within 1 m of it (m)
    rehearsal_truth_rms_m: float | None = None
    rehearsal_window_s: float | None = None
    closest_above_carrier_m: float | None = None

    def to_json(self) -> dict[str, Any]:
        return {
            "final_state": self.report.get("final_state"),
            "service_rc": self.service_rc,
            "touchdown_error_m": self.touchdown_error_m,
            "lander_height_above_pad_m": self.lander_height_above_pad_m,
            "lander_armed": self.lander_armed,
            "lander_mode": list(self.lander_mode),
            "max_tilt_deg": self.max_tilt_deg,
            "impact_speed_mps": self.impact_speed_mps,
            "failsafes": self.report.get("failsafes"),
            "events_tail": self.report.get("events", [])[-12:],
            "px4_statustexts_tail": [s[2] for s in self.lander_statustexts[-10:]],
            "lander_modes": [[round(t, 2), a, b, c] for t, a, b, c in self.lander_modes],
            "fault_s": self.fault_s,
            "fault_result": self.fault_result,
            "rehearsal_truth_rms_m": self.rehearsal_truth_rms_m,
            "rehearsal_window_s": self.rehearsal_window_s,
            "closest_above_carrier_m": self.closest_above_carrier_m,
            "rehearsal": self.report.get("rehearsal"),
        }


def run_service(
    pair: Pair,
    scenario: Path,
    config: Path,
    timeout_s: float,
    carrier_port: int = 14540 + CARRIER,
    during: Callable[[subprocess.Popen[str]], None] | None = None,
) -> tuple[dict[str, Any], int, str, Path]:
    """``avc-lander run`` on PX4's onboard links (14540 lander, 14541 carrier), with --auto-start."""
    report, tlog = pair.workdir / "REPORT.json", pair.workdir / "service.tlog"
    cmd = [
        sys.executable,
        "-m",
        "companion.cli",
        "run",
        "--connect",
        "udpin://127.0.0.1:14540",
        "--carrier-connect",
        f"udpin://127.0.0.1:{carrier_port}",
        "--carrier-sysid",
        "2",
        "--scenario",
        str(scenario),
        "--config",
        str(config),
        "--auto-start",
        "--report",
        str(report),
        "--tlog",
        str(tlog),
        "--trace",
        str(pair.workdir / "trace.json"),
        "--timeout",
        str(timeout_s),
        "--quiet",
    ]
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    svc = subprocess.Popen(
        cmd,
        cwd=REPO,
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        start_new_session=True,
    )
    try:
        if during is not None:
            during(svc)
        out, _ = svc.communicate(timeout=timeout_s + 30)
    except subprocess.TimeoutExpired:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(svc.pid, signal.SIGINT)
        out, _ = svc.communicate(timeout=15)
    with contextlib.suppress(ProcessLookupError, PermissionError):
        os.killpg(svc.pid, signal.SIGKILL)
    rep = json.loads(report.read_text()) if report.is_file() else {}
    return rep, svc.returncode, out, tlog


def judge(
    pair: Pair,
    report: dict[str, Any],
    rc: int,
    out: str,
    tlog: Path,
    pad_height_m: float = 0.0,
    since_s: float = 0.0,
) -> LandingResult:
    """The end state on truth: lander vs carrier pad (the carrier's truth position + pad height)."""
    g = pair.gcs
    write_truth(g, pair.workdir / "truth.csv")
    lt, ct = g.latest(LANDER), g.latest(CARRIER)
    err = hgt = None
    if lt is not None and ct is not None:
        err = math.hypot(lt.pos_ned_m[0] - ct.pos_ned_m[0], lt.pos_ned_m[1] - ct.pos_ned_m[1])
        hgt = -(lt.pos_ned_m[2] - ct.pos_ned_m[2]) - pad_height_m
    flown = [tr for tr in g.truth[LANDER] if tr.t_s >= since_s]
    near_ground = [tr.vel_ned_mps[2] for tr in flown if -tr.pos_ned_m[2] < 0.3]  # lander's ground: d = 0
    v = g.view[LANDER]
    return LandingResult(
        report,
        rc,
        out,
        err,
        hgt,
        v.armed,
        (v.main_mode, v.sub_mode),
        max((tr.tilt_deg for tr in flown), default=0.0),
        max(near_ground) if near_ground else None,
        list(v.statustexts),
        tlog,
        [mo for mo in v.modes if mo[0] >= since_s - 5.0],
    )


def write_truth(gcs: Gcs, path: Path) -> None:
    """SIH's ground truth of both vehicles as CSV (harness clock and unix s; NED m, m/s relative to the
    lander's home; q NED->FRD wxyz), for reading a flight after the test."""
    unix_minus_harness_s = time.time() - gcs.now()  # to line the rows up with a tlog's unix stamps
    rows = ["t_s,t_unix_s,vehicle,n_m,e_m,d_m,vn_mps,ve_mps,vd_mps,qw,qx,qy,qz"]
    for inst, name in ((LANDER, "lander"), (CARRIER, "carrier")):
        for tr in list(gcs.truth[inst]):
            vals = (*tr.pos_ned_m, *tr.vel_ned_mps, *tr.q_wxyz)
            t_unix = tr.t_s + unix_minus_harness_s
            rows.append(f"{tr.t_s:.3f},{t_unix:.3f},{name}," + ",".join(f"{v:.4f}" for v in vals))
    path.write_text("\n".join(rows) + "\n")


def write_inputs(workdir: Path, carrier_height_m: float = 0.0) -> tuple[Path, Path]:
    """The SIH quadx scenario (vehicle numbers from SIH's parameters) and the service config."""
    workdir.mkdir(parents=True, exist_ok=True)
    scen = workdir / "sih_quadx.toml"
    scen.write_text((HERE / "sih_quadx.toml").read_text())
    cfg = workdir / "service.toml"
    cfg.write_text((HERE / "service_px4.toml").read_text())
    return scen, cfg


class CarrierRelay:
    """A relay between the carrier's PX4 onboard link (PX4 14581 -> :14541) and the service (on
    ``service_port``), so a test can cut the carrier's telemetry (``cut``) as a real link would."""

    def __init__(self, service_port: int) -> None:
        self.service_port = service_port
        self.cut = threading.Event()
        self.dropped = 0
        self._px4 = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._px4.bind(("127.0.0.1", 14540 + CARRIER))
        self._svc = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._svc.bind(("127.0.0.1", 0))
        self._px4_addr: tuple[str, int] | None = None
        self._stop = threading.Event()
        self._th = [threading.Thread(target=f, daemon=True) for f in (self._up, self._down)]
        for th in self._th:
            th.start()

    def _up(self) -> None:  # PX4 -> service
        self._px4.settimeout(0.2)
        while not self._stop.is_set():
            try:
                data, addr = self._px4.recvfrom(65535)
            except TimeoutError:
                continue
            except OSError:
                return
            self._px4_addr = addr
            if self.cut.is_set():
                self.dropped += 1
            else:
                self._svc.sendto(data, ("127.0.0.1", self.service_port))

    def _down(self) -> None:  # service -> PX4
        self._svc.settimeout(0.2)
        while not self._stop.is_set():
            try:
                data = self._svc.recv(65535)
            except TimeoutError:
                continue
            except OSError:
                return
            if self._px4_addr is not None and not self.cut.is_set():
                self._px4.sendto(data, self._px4_addr)

    def close(self) -> None:
        self._stop.set()
        for th in self._th:
            th.join(1.0)
        self._px4.close()
        self._svc.close()


def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


CASES = ("static", "kill", "carrier-cut", "pilot-hold")


def fly(
    build: Path, workdir: Path, case: str = "static", timeout_s: float = 60.0, vision: bool = True
) -> LandingResult:
    """One case against a static carrier disarmed on the ground 3 m east of the lander's home; the
    lander starts in HOLD 3 m above its home and the service (``--auto-start``) takes it from there.

    - ``static``: the service lands it on the carrier's pad (the carrier's truth position);
    - ``kill``: SIGKILL of the service (and its worker) 2 s after PX4 reports OFFBOARD;
    - ``carrier-cut``: the carrier's link to the service goes silent 2 s after OFFBOARD, for good;
    - ``pilot-hold``: a ground station switches PX4 to HOLD 2 s after OFFBOARD.

    ``vision`` (default): both EKFs fuse mocap-grade external vision in one frame (as the paper
    flew); False: GPS only, each EKF with its own origin.
    """
    if case not in CASES:
        raise ValueError(f"case {case!r}: must be one of {CASES}")
    scen, cfg = write_inputs(workdir)
    with px4_pair(build, workdir, carrier_offset_en_m=(3.0, 0.0), vision=vision) as pair:
        g = pair.gcs
        take_off_to(pair, LANDER, (0.0, 0.0, -3.0))
        relay = None  # opened after the take-off: a failed take-off must not leave :14541 bound
        carrier_port = 14540 + CARRIER
        if case == "carrier-cut":
            carrier_port = _free_udp_port()
            relay = CarrierRelay(carrier_port)
        t0 = g.now()
        lv = g.view[LANDER]
        fault: dict[str, float | int] = {}

        def during(svc: subprocess.Popen[str]) -> None:
            if case == "static":
                return
            t_svc = g.now()

            def engaged() -> bool:  # a switch into OFFBOARD after the service started
                return any(m[0] >= t_svc and m[1] == PX4_MAIN_OFFBOARD for m in lv.modes)

            try:
                g.wait(lambda: engaged() or svc.poll() is not None, 30.0, "OFFBOARD")
            except TimeoutError:
                return
            end = g.now() + 2.0
            g.wait(lambda: g.now() > end, 3.0, "the approach")
            if svc.poll() is not None:
                return
            fault["t"] = g.now()
            if case == "kill":
                with contextlib.suppress(ProcessLookupError):
                    os.killpg(svc.pid, signal.SIGKILL)
            elif case == "carrier-cut" and relay is not None:
                relay.cut.set()
            elif case == "pilot-hold":
                fault["result"] = g.set_mode(LANDER, PX4_MAIN_AUTO, PX4_SUB_LOITER)

        try:
            rep, rc, out, tlog = run_service(
                pair, scen, cfg, timeout_s, carrier_port=carrier_port, during=during
            )
            if case == "kill":  # PX4's own failsafe (RTL without RC) lands it: wait for the disarm
                with contextlib.suppress(TimeoutError):
                    g.wait(lambda: not lv.armed, 60.0, "PX4 to land and disarm after the kill")
            end = g.now() + 4.0  # PX4 disarms ~2 s after its land detector says landed
            g.wait(lambda: g.now() > end, 6.0, "settle")
            res = judge(pair, rep, rc, out, tlog, since_s=t0)
            res.fault_s = fault.get("t")
            res.fault_result = int(fault["result"]) if "result" in fault else None
            return res
        finally:
            if relay is not None:
                relay.close()


def fly_static(build: Path, workdir: Path, timeout_s: float = 60.0) -> LandingResult:
    return fly(build, workdir, "static", timeout_s)


# the rehearsal case (issue "Land on genuine PX4"): SIH vehicles never touch, so on a moving
# carrier the landing is flown to a point this far above its pad and held there
REHEARSAL_CLEARANCE_M = 0.5
REHEARSAL_HOLD_S = 6.0
REHEARSAL_SETTLE_S = 1.0  # the first second at the point is not judged (the arrival)
CIRCLE_RADIUS_M, CIRCLE_SPEED_MPS, CIRCLE_HEIGHT_M = 1.5, 1.0, 2.0


class CircleStream:
    """Streams the carrier's OFFBOARD setpoints (position, velocity, yaw 0) along a horizontal
    circle in the truth frame at 20 Hz with a 1 Hz GCS heartbeat, from a thread, from ``start``
    on; before it holds the circle's first point."""

    def __init__(
        self, pair: Pair, centre_ned_m: tuple[float, float, float], local_minus_truth: tuple[float, ...]
    ):
        self.g, self.centre, self.off = pair.gcs, centre_ned_m, local_minus_truth
        self.omega = CIRCLE_SPEED_MPS / CIRCLE_RADIUS_M
        self.t_start: float | None = None
        self._stop = threading.Event()
        self._th = threading.Thread(target=self._run, daemon=True)

    def point(self, t: float) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
        a = 0.0 if self.t_start is None else self.omega * max(t - self.t_start, 0.0)
        r, w = CIRCLE_RADIUS_M, 0.0 if self.t_start is None else self.omega
        n, e, d = self.centre
        pos = (n + r * math.cos(a), e + r * math.sin(a), d)
        vel = (-r * w * math.sin(a), r * w * math.cos(a), 0.0)
        return pos, vel

    def run_in_background(self) -> None:
        self._th.start()

    def start(self) -> None:
        self.t_start = self.g.now()

    def _run(self) -> None:
        next_hb = 0.0
        while not self._stop.is_set():
            t = self.g.now()
            if t >= next_hb:
                self.g.heartbeat(CARRIER)
                next_hb = t + 1.0
            pos, vel = self.point(t)
            local = tuple(p + o for p, o in zip(pos, self.off, strict=True))
            self.g.position_velocity_target(CARRIER, local, vel, 0.0)  # type: ignore[arg-type]
            time.sleep(0.05)

    def close(self) -> None:
        self._stop.set()
        self._th.join(1.0)


def fly_rehearsal(build: Path, workdir: Path, timeout_s: float = 90.0) -> LandingResult:
    """A rehearsal on a carrier flying a 1 m/s circle (radius 1.5 m, 2 m up, centred on its home
    3 m east of the lander's): the service (``mission.rehearsal_clearance_m`` 0.5 m) flies the
    landing to 0.5 m above the carrier, holds there ``REHEARSAL_HOLD_S``, climbs away and leaves
    the lander in PX4's HOLD. Judged on SIH's truth: station keeping RMS (3-D, lander minus the
    carrier raised by the clearance) over the hold less its first second."""
    scen, cfg = write_inputs(workdir)
    mission = f"rehearsal_clearance_m = {REHEARSAL_CLEARANCE_M}\nrehearsal_hold_s = {REHEARSAL_HOLD_S}\n"
    cfg.write_text(cfg.read_text() + "\n[mission]\n" + mission)
    with px4_pair(build, workdir, carrier_offset_en_m=(3.0, 0.0), vision=True) as pair:
        g = pair.gcs
        c0 = g.latest(CARRIER)
        assert c0 is not None
        centre = (c0.pos_ned_m[0], c0.pos_ned_m[1], -CIRCLE_HEIGHT_M)
        first = (centre[0] + CIRCLE_RADIUS_M, centre[1], centre[2])
        off = take_off_to(pair, CARRIER, first, hold=False)
        circle = CircleStream(pair, centre, off)
        circle.run_in_background()
        try:
            circle.start()
            take_off_to(pair, LANDER, (0.0, 0.0, -3.0))
            t0 = g.now()
            rep, rc, out, tlog = run_service(pair, scen, cfg, timeout_s)
            end = g.now() + 2.0
            g.wait(lambda: g.now() > end, 3.0, "settle")
            res = judge(pair, rep, rc, out, tlog, since_s=t0)
        finally:
            circle.close()
        res.rehearsal_truth_rms_m, res.rehearsal_window_s = _rehearsal_on_truth(g, rep)
        res.closest_above_carrier_m = _closest_above_carrier(g, t0)
        return res


def _lander_over_carrier(g: Gcs, t_from_s: float, t_to_s: float = math.inf) -> Any:
    """(N, 3) lander minus carrier on truth (NED m, the carrier interpolated to the lander's
    samples) for the lander's samples in [t_from_s, t_to_s] (harness clock)."""
    import numpy as np

    lander, carrier = list(g.truth[LANDER]), list(g.truth[CARRIER])
    tl = np.array([x.t_s for x in lander])
    pl = np.array([x.pos_ned_m for x in lander]).reshape(-1, 3)
    tc = np.array([x.t_s for x in carrier])
    pc = np.array([x.pos_ned_m for x in carrier]).reshape(-1, 3)
    sel = (tl >= t_from_s) & (tl <= t_to_s)
    if not sel.any() or len(tc) == 0:
        return np.zeros((0, 3))
    return pl[sel] - np.stack([np.interp(tl[sel], tc, pc[:, k]) for k in range(3)], axis=1)


def _rehearsal_on_truth(g: Gcs, report: dict[str, Any]) -> tuple[float | None, float | None]:
    """RMS of lander - (carrier + clearance up) on truth between the service's REHEARSE (plus
    REHEARSAL_SETTLE_S) and CLIMB_AWAY, placed on the harness clock by the report's t0_unix_s."""
    import numpy as np

    t0u = report.get("t0_unix_s")
    marks = {m["to"]: m["t_s"] for m in report.get("mission", [])}
    if t0u is None or "REHEARSE" not in marks or "CLIMB_AWAY" not in marks:
        return None, None
    harness_minus_unix = g.now() - time.time()
    a = t0u + marks["REHEARSE"] + REHEARSAL_SETTLE_S + harness_minus_unix
    b = t0u + marks["CLIMB_AWAY"] + harness_minus_unix
    rel = _lander_over_carrier(g, a, b)
    if len(rel) < 10:
        return None, b - a
    err = rel - np.array([0.0, 0.0, -REHEARSAL_CLEARANCE_M])  # NED: up is -d
    return float(np.sqrt(np.mean(np.sum(err**2, axis=1)))), b - a


def _closest_above_carrier(g: Gcs, since_s: float) -> float | None:
    """The lowest truth height of the lander above the carrier while within 1 m of it horizontally."""
    import numpy as np

    rel = _lander_over_carrier(g, since_s)
    near = np.linalg.norm(rel[:, 0:2], axis=1) < 1.0
    return float(np.min(-rel[near, 2])) if near.any() else None  # NED: height above is -d


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n", 1)[0])
    ap.add_argument("case", choices=(*CASES, "rehearsal"))
    ap.add_argument("--build", default=os.environ.get("AVC_PX4_BUILD"), help="px4_sitl_default folder")
    ap.add_argument("--workdir", default="/tmp/avc-px4")
    ap.add_argument("--timeout", type=float, default=60.0)
    ap.add_argument("--gps", action="store_true", help="GPS only (default: mocap-grade external vision)")
    a = ap.parse_args(argv)
    if not a.build or not (Path(a.build) / "bin" / "px4").is_file():
        print("--build (or AVC_PX4_BUILD) must name a px4_sitl_default build folder", file=sys.stderr)
        return 2
    if a.case == "rehearsal":
        res = fly_rehearsal(Path(a.build).resolve(), Path(a.workdir), max(a.timeout, 90.0))
    else:
        res = fly(Path(a.build).resolve(), Path(a.workdir), a.case, a.timeout, vision=not a.gps)
    print(json.dumps(res.to_json(), indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
