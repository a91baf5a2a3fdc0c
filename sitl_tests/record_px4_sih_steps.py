"""Record the open-loop step sequence of issue 10 from genuine PX4 SITL (SIH quadx).

    AVC_PX4_BUILD=/path/to/PX4-Autopilot/build/px4_sitl_default \\
        .venv/bin/python sitl_tests/record_px4_sih_steps.py --out sitl_tests/data/px4_sih_steps.tlog

Starts one PX4 SIH instance (fresh parameters, a temporary working folder), talks to it on its
onboard link only (PX4 sends to 127.0.0.1:14540+I, listens on 14580+I), as a companion would
(system I+1, component 191, HEARTBEAT 1 Hz), streams SET_ATTITUDE_TARGET type_mask 7 at 50 Hz and
flies :data:`mav_link.mock.calibration.STEPS` from a hover at thrust 0.5: a +10 deg roll step held
1.5 s then released, a 10 deg pitch held 1 s, +0.1 and -0.1 thrust for 1 s, thrust 0.500 held;
then an open-loop descent to the ground (thrust 0.46), tilt commanded on the ground (roll 10 deg,
thrust 0.3, 5 s), then level at thrust 0.085 until PX4 disarms (its land detector and auto-disarm
under OFFBOARD attitude control). Every packet in and out goes to ``--out`` (.tlog); SIH's ground
truth (HIL_STATE_QUATERNION on the sihsim link, 19410+I) to ``--truth-out``.

Skips cleanly (exit 0, one line) when AVC_PX4_BUILD is not set or names no PX4 build.
Everything is on loopback. Stop it with Ctrl-C: PX4 is stopped too.
"""

from __future__ import annotations

import argparse
import math
import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))
os.environ.setdefault("MAVLINK20", "1")

from pymavlink.dialects.v20 import common as m  # noqa: E402

from mav_link import frames  # noqa: E402
from mav_link.mock.calibration import STEPS, Step  # noqa: E402
from mav_link.tlog import TlogWriter  # noqa: E402

OFFBOARD = (1, 6, 0)  # DO_SET_MODE: base mode CUSTOM, PX4 main mode 6 (OFFBOARD)
COMP = 191


def px4_build() -> Path | None:
    """The px4_sitl_default build AVC_PX4_BUILD names, or None."""
    env = os.environ.get("AVC_PX4_BUILD")
    if not env:
        return None
    p = Path(env)
    return p if (p / "bin" / "px4").is_file() and (p / "etc").is_dir() else None


class Px4Link:
    """The onboard link: our socket on 127.0.0.1:14540+I, PX4 at 127.0.0.1:14580+I; every packet
    in and out recorded."""

    def __init__(self, instance: int, tlog: TlogWriter) -> None:
        self.sysid = instance + 1
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 14540 + instance))
        self.sock.setblocking(False)
        self.px4 = ("127.0.0.1", 14580 + instance)
        self.tx = m.MAVLink(None, srcSystem=self.sysid, srcComponent=COMP)
        self.rx = m.MAVLink(None)
        self.rx.robust_parsing = True
        self.tlog = tlog
        self.last: dict[str, object] = {}
        self.texts: list[tuple[float, str]] = []

    def send(self, msg: object) -> None:
        buf = bytes(msg.pack(self.tx))  # type: ignore[attr-defined]
        self.tx.seq = (self.tx.seq + 1) % 256
        self.tlog.write(buf)
        self.sock.sendto(buf, self.px4)

    def poll(self) -> None:
        while True:
            try:
                data, _ = self.sock.recvfrom(65535)
            except BlockingIOError:
                return
            self.tlog.write_frames(data)
            for msg in self.rx.parse_buffer(data) or []:
                t = msg.get_type()
                if msg.get_srcSystem() != self.sysid or t == "BAD_DATA":
                    continue
                self.last[t] = msg
                if t == "STATUSTEXT":
                    self.texts.append((time.time(), str(msg.text)))
                    print(f"  PX4: {msg.text}", flush=True)


def attitude_target(link: Px4Link, roll_deg: float, pitch_deg: float, thrust: float) -> object:
    """SET_ATTITUDE_TARGET type_mask 7 for a roll/pitch (PX4's FRD sense: roll right wing down,
    pitch nose up) at yaw 0 (north)."""
    q = frames.quat_ned_frd_from_euler(math.radians(roll_deg), math.radians(pitch_deg), 0.0)
    return m.MAVLink_set_attitude_target_message(
        0, link.sysid, 1, 7, [float(v) for v in q], 0.0, 0.0, 0.0, float(thrust)
    )


def command(link: Px4Link, cmd: int, *params: float) -> None:
    p = [*params, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0][:7]
    link.send(m.MAVLink_command_long_message(link.sysid, 1, cmd, 0, *p))


def fly(link: Px4Link, truth_sock: socket.socket | None, truth_log: TlogWriter | None) -> None:
    period = 0.02
    next_hb = 0.0
    phase_t0 = time.monotonic()
    state = "wait_ekf"
    schedule: list[Step] = []
    step_i = 0
    step_t0 = 0.0
    sp = (0.0, 0.0, 0.0)
    contact_since: float | None = None
    deadline = time.monotonic() + 240.0
    while time.monotonic() < deadline:
        now = time.monotonic()
        link.poll()
        if truth_sock is not None and truth_log is not None:
            while True:
                try:
                    data, _ = truth_sock.recvfrom(65535)
                except BlockingIOError:
                    break
                truth_log.write_frames(data)
        if now >= next_hb:
            next_hb = now + 1.0
            link.send(m.MAVLink_heartbeat_message(18, 8, 0, 0, 4, 3))  # ONBOARD_CONTROLLER, INVALID
        hb = link.last.get("HEARTBEAT")
        armed = bool(hb is not None and int(hb.base_mode) & 128)  # type: ignore[attr-defined]
        main_mode = (int(hb.custom_mode) >> 16) & 0xFF if hb is not None else -1  # type: ignore[attr-defined]
        if state == "wait_ekf":
            gpi = link.last.get("GLOBAL_POSITION_INT")
            if gpi is not None and now - phase_t0 > 20.0:
                state, phase_t0 = "prestream", now
                print("EKF has a global position: streaming setpoints", flush=True)
        elif state == "prestream" and now - phase_t0 > 2.0:
            command(link, 400, 1.0)
            state, phase_t0 = "arming", now
        elif state == "arming":
            if armed:
                command(link, 176, *OFFBOARD)
                state, phase_t0 = "offboard", now
            elif now - phase_t0 > 2.0:
                command(link, 400, 1.0)
                phase_t0 = now
        elif state == "offboard":
            if armed and main_mode == 6:
                state, schedule, step_i, step_t0 = "steps", list(STEPS), 0, now
                print("OFFBOARD: flying the steps", flush=True)
            elif now - phase_t0 > 1.0:
                command(link, 176, *OFFBOARD)
                phase_t0 = now
        elif state == "steps":
            while step_i < len(schedule) and now - step_t0 >= schedule[step_i].duration_s:
                step_t0 += schedule[step_i].duration_s
                step_i += 1
            if step_i >= len(schedule):
                state, phase_t0 = "descend", now
                print("steps done: open-loop descent", flush=True)
            else:
                s = schedule[step_i]
                sp = (s.roll_deg, s.pitch_deg, s.thrust)
        elif state == "descend":
            sp = (0.0, 0.0, 0.46)
            lpn = link.last.get("LOCAL_POSITION_NED")
            still = lpn is not None and abs(float(lpn.vz)) < 0.05  # type: ignore[attr-defined]
            if still and now - phase_t0 > 3.0:
                contact_since = contact_since or now
                if now - contact_since > 1.0:
                    state, phase_t0 = "tilt_on_ground", now
                    print("on the ground: tilt commanded", flush=True)
            else:
                contact_since = None
            if now - phase_t0 > 60.0:
                state, phase_t0 = "level_low", now
        elif state == "tilt_on_ground":
            sp = (10.0, 0.0, 0.3)
            if now - phase_t0 > 5.0:
                state, phase_t0 = "level_low", now
                print("level, thrust 0.085: waiting for PX4's land detector", flush=True)
        elif state == "level_low":
            sp = (0.0, 0.0, 0.085)
            if not armed and now - phase_t0 > 0.5:
                print(f"disarmed {now - phase_t0:.2f} s after thrust 0.085", flush=True)
                state, phase_t0 = "after", now
            elif now - phase_t0 > 30.0:
                print("no disarm in 30 s", flush=True)
                return
        elif state == "after" and now - phase_t0 > 2.0:
            return
        if state not in ("wait_ekf", "after"):
            link.send(attitude_target(link, *sp))
        time.sleep(max(0.0, period - (time.monotonic() - now)))
    print("timed out", flush=True)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", type=Path, required=True, help="tlog of the onboard link (both directions)")
    ap.add_argument("--truth-out", type=Path, default=None, help="tlog of SIH's ground truth (sihsim link)")
    ap.add_argument("--instance", type=int, default=0, help="PX4 instance I (ports 14540+I / 14580+I)")
    ap.add_argument("--keep-rootfs", action="store_true", help="keep PX4's working folder (logs)")
    args = ap.parse_args(argv)
    build = px4_build()
    if build is None:
        print("skipped: AVC_PX4_BUILD does not name a px4_sitl_default build (bin/px4, etc/)")
        return 0
    root = Path(tempfile.mkdtemp(prefix=f"avc_px4_steps_{args.instance}_"))
    env = dict(os.environ, PX4_SIM_MODEL="sihsim_quadx", PX4_SIMULATOR="sihsim", HEADLESS="1")
    for p in (args.out, args.truth_out):
        if p is not None and p.exists():
            p.unlink()
    tlog = TlogWriter(args.out)
    truth_log = TlogWriter(args.truth_out) if args.truth_out else None
    link = Px4Link(args.instance, tlog)
    truth_sock = None
    if truth_log is not None:
        truth_sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        truth_sock.bind(("127.0.0.1", 19410 + args.instance))
        truth_sock.setblocking(False)
    with open(root / "px4.log", "w") as plog:
        proc = subprocess.Popen(
            [str(build / "bin" / "px4"), "-d", "-i", str(args.instance), str(build / "etc"), "-w", str(root)],
            cwd=root,
            env=env,
            stdout=plog,
            stderr=subprocess.STDOUT,
            stdin=subprocess.DEVNULL,
            start_new_session=True,
        )
        try:
            fly(link, truth_sock, truth_log)
        except KeyboardInterrupt:
            print("interrupted", flush=True)
        finally:
            proc.send_signal(signal.SIGINT)
            try:
                proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
            tlog.close()
            if truth_log is not None:
                truth_log.close()
    print(f"wrote {args.out} ({tlog.records} records); PX4 log in {root / 'px4.log'}")
    if not args.keep_rootfs:
        shutil.copy(root / "px4.log", args.out.with_suffix(".px4.log"))
        shutil.rmtree(root, ignore_errors=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
