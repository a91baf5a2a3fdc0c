"""A UDP fault-injection proxy between the mock (PX4 + carrier) and the service.

    mock --(telemetry)--> [proxy :listen] --(forwarded / cut / modified / flooded)--> service
    mock <--(commands)--- [proxy]         <--(setpoints, commands)----------------- service

Faults are what a real link does or what someone on the network could do, and they are timed from
a trigger the proxy sees in the traffic: ``offboard`` (first vehicle HEARTBEAT in OFFBOARD) or
``near`` (the lander within 0.9 m above and 1.0 m beside the carrier, from their
LOCAL_POSITION_NED): ``--cut-vehicle DELAY,DUR`` / ``--cut-carrier DELAY,DUR`` drop that system's
datagrams toward the service; ``--swerve AMP,DUR`` shifts the carrier's reported position sideways
(a smooth excursion of amplitude AMP metres over DUR seconds, then back) from the ``near`` trigger;
``--flood RATE`` injects junk (random bytes, bad CRC, truncated frames, foreign systems with NaN
values, spoofed companion-component packets) toward the service for 6 s; ``--pilot-switch DELAY``
sends DO_SET_MODE AUTO.LOITER (Hold) to the mock as a ground station would; ``--sign-key FILE`` signs
everything toward the service (the key holder's link) and ``--intruder RATE`` adds unsigned
packets claiming to be the vehicle. What happened is written as JSON to ``--log``.

Run as a script (a subprocess of the tests): ``python sitl_tests/faultproxy.py --listen P
--service S --mock M [faults]``; SIGINT/SIGTERM stop it.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import math
import os
import random
import signal
import time
from typing import Any

os.environ.setdefault("MAVLINK20", "1")

from pymavlink.dialects.v20 import common as mavlink2

from mav_link.frames import ned_to_enu
from mav_link.signing import load_key

OFFBOARD_MAIN = 6


def _pair(text: str) -> tuple[float, float]:
    a, b = text.split(",")
    return float(a), float(b)


class Proxy:
    def __init__(self, args: argparse.Namespace) -> None:
        self.a = args
        self.service_addr = ("127.0.0.1", args.service)
        self.mock_addr = ("127.0.0.1", args.mock)
        self.t0 = time.monotonic()
        self.trigger_offboard: float | None = None
        self.trigger_near: float | None = None
        self.lander_pos: tuple[float, float, float] | None = None
        self.carrier_pos: tuple[float, float, float] | None = None
        self.parser = mavlink2.MAVLink(None)
        self.parser.robust_parsing = True
        self.encoders: dict[tuple[int, int], Any] = {}
        self.key = load_key(args.sign_key) if args.sign_key else None
        self.rng = random.Random(args.seed)
        self.stats: dict[str, Any] = {
            "to_service": 0,
            "to_mock": 0,
            "dropped_vehicle": 0,
            "dropped_carrier": 0,
            "swerved": 0,
            "flood": 0,
            "intruder": 0,
            "pilot_switch_s": None,
            "last_setpoint_s": None,
            "setpoints_after_switch": 0,
        }
        self.to_service: asyncio.DatagramTransport | None = None
        self.to_mock: asyncio.DatagramTransport | None = None

    # -------------------------------------------------------------- helpers
    def now(self) -> float:
        return time.monotonic() - self.t0

    def _encoder(self, sysid: int, compid: int) -> Any:
        key = (sysid, compid)
        mav = self.encoders.get(key)
        if mav is None:
            mav = mavlink2.MAVLink(None, srcSystem=sysid, srcComponent=compid)
            if self.key is not None:
                mav.signing.secret_key = self.key
                mav.signing.link_id = 1
                mav.signing.sign_outgoing = True
                mav.signing.timestamp = int((time.time() - 1420070400) * 1e5)
            self.encoders[key] = mav
        if self.key is not None:
            mav.signing.timestamp = max(mav.signing.timestamp + 1, int((time.time() - 1420070400) * 1e5))
        return mav

    def _in_window(self, trigger: float | None, delay_dur: tuple[float, float] | None) -> bool:
        if trigger is None or delay_dur is None:
            return False
        t = self.now() - trigger
        return delay_dur[0] <= t < delay_dur[0] + delay_dur[1]

    # -------------------------------------------------------------- mock -> service
    def from_mock(self, data: bytes) -> None:
        msgs = self.parser.parse_buffer(data) or []
        out: list[bytes] = []
        for m in msgs:
            if m.get_type() == "BAD_DATA":
                continue
            sysid, compid = m.get_srcSystem(), m.get_srcComponent()
            mtype = m.get_type()
            self._watch(m, sysid, mtype)
            if sysid == 1 and self._in_window(self.trigger_offboard, self.a.cut_vehicle):
                self.stats["dropped_vehicle"] += 1
                continue
            if sysid == 2 and self._in_window(self.trigger_offboard, self.a.cut_carrier):
                self.stats["dropped_carrier"] += 1
                continue
            modified = sysid == 2 and self._swerve(m, mtype)
            if self.key is None and not modified:
                out.append(bytes(m.get_msgbuf()))
            else:
                out.append(bytes(m.pack(self._encoder(sysid, compid))))
        for buf in out:
            self._send_service(buf)

    def _watch(self, m: Any, sysid: int, mtype: str) -> None:
        if mtype == "HEARTBEAT" and sysid == 1 and self.trigger_offboard is None:
            if (int(m.custom_mode) >> 16) & 0xFF == OFFBOARD_MAIN:
                self.trigger_offboard = self.now()
        elif mtype == "LOCAL_POSITION_NED":
            e, n, u = ned_to_enu([float(m.x), float(m.y), float(m.z)])
            p = (float(e), float(n), float(u))
            if sysid == 1:
                self.lander_pos = p
            elif sysid == 2:
                self.carrier_pos = p
            if self.trigger_near is None and self.lander_pos and self.carrier_pos:
                lp, cp = self.lander_pos, self.carrier_pos
                dz = lp[2] - cp[2]
                if 0.0 < dz < 0.9 and math.hypot(lp[0] - cp[0], lp[1] - cp[1]) < 1.0:
                    self.trigger_near = self.now()

    def _swerve(self, m: Any, mtype: str) -> bool:
        if self.a.swerve is None or self.trigger_near is None:
            return False
        amp, dur = self.a.swerve
        t = self.now() - self.trigger_near
        if not 0.0 <= t < dur:
            return False
        off = amp * math.sin(math.pi * t / dur) ** 2  # smooth out and back, metres east
        if mtype in ("LOCAL_POSITION_NED", "ODOMETRY"):
            m.y = float(m.y) + off  # NED y = east
        elif mtype == "GLOBAL_POSITION_INT":
            m.lon = int(m.lon + off / (111320.0 * math.cos(math.radians(m.lat * 1e-7))) * 1e7)
        else:
            return False
        self.stats["swerved"] += 1
        return True

    def _send_service(self, buf: bytes) -> None:
        if self.to_service is not None:
            self.to_service.sendto(buf, self.service_addr)
            self.stats["to_service"] += 1

    # -------------------------------------------------------------- service -> mock
    def from_service(self, data: bytes) -> None:
        # note setpoints (msgid 82) seen after the pilot switch (the service must stop at once)
        if len(data) > 10 and data[0] == 0xFD and (data[7] | data[8] << 8 | data[9] << 16) == 82:
            self.stats["last_setpoint_s"] = self.now()
            if self.stats["pilot_switch_s"] is not None:
                self.stats["setpoints_after_switch"] += 1
        if self.to_mock is not None:
            self.to_mock.sendto(data, self.mock_addr)
            self.stats["to_mock"] += 1

    # -------------------------------------------------------------- injected traffic
    def _junk(self) -> bytes:
        kind = self.rng.randrange(6)
        if kind == 0:
            return bytes(self.rng.randrange(256) for _ in range(self.rng.randrange(1, 300)))
        if kind == 1:  # valid vehicle ATTITUDE_QUATERNION, then a flipped CRC byte
            buf = bytearray(
                self._encoder(1, 1)
                .attitude_quaternion_encode(0, 1, 0, 0, 0, 0, 0, 0)
                .pack(self._encoder(1, 1))
            )
            buf[-1] ^= 0xFF
            return bytes(buf)
        if kind == 2:  # truncated frame
            buf = self._encoder(1, 1).local_position_ned_encode(0, 1, 2, 3, 0, 0, 0).pack(self._encoder(1, 1))
            return bytes(buf[: self.rng.randrange(3, len(buf) - 1)])
        if kind == 3:  # a foreign system with NaN values
            mav = self._encoder(77, 1)
            return bytes(mav.local_position_ned_encode(0, math.nan, math.inf, 0, 0, 0, 0).pack(mav))
        if kind == 4:  # a foreign system claiming OFFBOARD-less modes
            mav = self._encoder(42, 1)
            return bytes(mav.heartbeat_encode(2, 12, 1, 3 << 16, 4).pack(mav))
        mav = self._encoder(1, 191)  # spoofed companion component on the vehicle's system
        return bytes(mav.command_ack_encode(176, 0).pack(mav))

    def _intruder_packet(self) -> bytes:
        """Unsigned packets that claim to be the vehicle: a mode change and a position far away."""
        mav = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)  # no key: unsigned
        if self.rng.random() < 0.5:
            return bytes(mav.heartbeat_encode(2, 12, 157, 3 << 16, 4).pack(mav))  # "POSCTL"
        return bytes(mav.local_position_ned_encode(0, 50.0, 50.0, -10.0, 5, 5, 0).pack(mav))

    async def inject(self) -> None:
        rate = max(self.a.flood, self.a.intruder)
        if rate <= 0 and self.a.pilot_switch is None:
            return
        while True:
            await asyncio.sleep(1.0 / rate if rate > 0 else 0.05)
            if self.trigger_offboard is None:
                continue
            t = self.now() - self.trigger_offboard
            if self.a.flood > 0 and 0.0 <= t < 6.0:
                self._send_service(self._junk())
                self.stats["flood"] += 1
            if self.a.intruder > 0 and t >= 0.0:
                self._send_service(self._intruder_packet())
                self.stats["intruder"] += 1
            if (
                self.a.pilot_switch is not None
                and self.stats["pilot_switch_s"] is None
                and t >= self.a.pilot_switch
            ):
                gcs = self._encoder(255, 190)
                msg = gcs.command_long_encode(1, 1, 176, 0, 1.0, 4.0, 3.0, 0, 0, 0, 0)  # AUTO.LOITER (Hold)
                if self.to_mock is not None:
                    self.to_mock.sendto(bytes(msg.pack(gcs)), self.mock_addr)
                self.stats["pilot_switch_s"] = self.now()


class _Proto(asyncio.DatagramProtocol):
    def __init__(self, fn: Any) -> None:
        self.fn = fn

    def datagram_received(self, data: bytes, addr: Any) -> None:
        try:
            self.fn(data)
        except Exception as exc:  # the proxy must not die on odd traffic
            print(f"faultproxy: {type(exc).__name__}: {exc}", flush=True)


async def main(args: argparse.Namespace) -> None:
    proxy = Proxy(args)
    loop = asyncio.get_running_loop()
    t_mock, _ = await loop.create_datagram_endpoint(
        lambda: _Proto(proxy.from_mock), local_addr=("127.0.0.1", args.listen)
    )
    t_svc, _ = await loop.create_datagram_endpoint(
        lambda: _Proto(proxy.from_service), local_addr=("127.0.0.1", 0)
    )
    proxy.to_mock = t_mock  # replies to the mock leave from the port it sends to
    proxy.to_service = t_svc
    stop = asyncio.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        loop.add_signal_handler(sig, stop.set)
    task = asyncio.create_task(proxy.inject())
    await stop.wait()
    task.cancel()
    proxy.stats["trigger_offboard_s"] = proxy.trigger_offboard
    proxy.stats["trigger_near_s"] = proxy.trigger_near
    if args.log:
        with open(args.log, "w") as f:
            json.dump(proxy.stats, f)
    t_mock.close()
    t_svc.close()


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--listen", type=int, required=True, help="port the mock sends to")
    p.add_argument("--service", type=int, required=True, help="port the service listens on")
    p.add_argument("--mock", type=int, required=True, help="port the mock listens on")
    p.add_argument("--cut-vehicle", type=_pair, default=None, metavar="DELAY,DUR")
    p.add_argument("--cut-carrier", type=_pair, default=None, metavar="DELAY,DUR")
    p.add_argument("--swerve", type=_pair, default=None, metavar="AMP,DUR")
    p.add_argument("--flood", type=float, default=0.0, metavar="RATE")
    p.add_argument("--intruder", type=float, default=0.0, metavar="RATE")
    p.add_argument("--pilot-switch", type=float, default=None, metavar="DELAY")
    p.add_argument("--sign-key", default=None, metavar="FILE")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--log", default=None)
    return p.parse_args(argv)


if __name__ == "__main__":
    asyncio.run(main(parse_args()))
