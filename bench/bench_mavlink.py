"""MAVLink layer benchmark: `.venv/bin/python bench/bench_mavlink.py [--samples N] [--json PATH]`.

1. Decode rate: every record of the recorded PX4 logs (sitl_tests/data) through mav_link's Decoder
   (pymavlink parse + CRC + typed, frame-converted states), records held in memory, one core.
   pymavlink's bare parse_buffer on the same records is shown for reference.
2. UDP round trip over loopback: the companion Link sends COMMAND_LONG, a small echo peer in a
   separate process (pymavlink, blocking socket) decodes it and answers COMMAND_ACK, the Link
   decodes that and resolves the waiter. p50/p99 over N samples.
3. The same through `avc-lander mock` (skip with --no-mock), its telemetry streaming meanwhile.
Figures only; nothing here is asserted in tests.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import platform
import statistics
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from mav_link.codec import Decoder, DecoderConfig  # noqa: E402
from mav_link.connection import ConnectionSpec  # noqa: E402
from mav_link.states import CommandAck, Event  # noqa: E402
from mav_link.tlog import iter_tlog  # noqa: E402
from mav_link.transport import Link, open_link  # noqa: E402

DATA = ROOT / "sitl_tests" / "data"
PX4_LOGS = ["px4_sih_offboard_attitude.tlog", "px4_sih_carrier_and_lander.tlog", "px4_sih_link_loss.tlog"]

ECHO_PEER = r"""
import socket, sys
from pymavlink.dialects.v20 import common as m
sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
sock.bind(("127.0.0.1", 0))
print(sock.getsockname()[1], flush=True)
rx = m.MAVLink(None); rx.robust_parsing = True
tx = m.MAVLink(None, 1, 1)
while True:
    data, addr = sock.recvfrom(2048)
    for msg in rx.parse_buffer(data) or []:
        if msg.get_type() == "COMMAND_LONG":
            if msg.command == 0xFFFF:
                sys.exit(0)
            ack = tx.command_ack_encode(
                msg.command, 0, 0, int(msg.param1), msg.get_srcSystem(), msg.get_srcComponent()
            )
            sock.sendto(ack.pack(tx), addr)
            tx.seq = (tx.seq + 1) % 256
"""


def bench_decode(repeat: int) -> list[dict[str, float | str | int]]:
    from pymavlink.dialects.v20 import common as mavlink2

    rows: list[dict[str, float | str | int]] = []
    for name in PX4_LOGS:
        recs = [(r.t_s, r.data) for r in iter_tlog(DATA / name)]
        nbytes = sum(len(d) for _, d in recs)
        best = best_raw = float("inf")
        for _ in range(repeat):
            dec = Decoder(DecoderConfig(vehicle_system_id=1, carrier_system_id=2))
            t0 = time.perf_counter()
            for t, d in recs:
                dec.feed_datagram(d, t)
            best = min(best, time.perf_counter() - t0)
            raw = mavlink2.MAVLink(None)
            raw.robust_parsing = True
            t0 = time.perf_counter()
            for _, d in recs:
                raw.parse_buffer(d)
            best_raw = min(best_raw, time.perf_counter() - t0)
        rows.append(
            {
                "log": name,
                "messages": len(recs),
                "MB": nbytes / 1e6,
                "decoder_s": best,
                "msgs_per_s": len(recs) / best,
                "pymavlink_parse_msgs_per_s": len(recs) / best_raw,
                "states_emitted_per_msg": dec.counters.applied / max(1, dec.counters.decoded),
            }
        )
    return rows


WARMUP = 20


async def _round_trips(
    link: Link,
    samples: int,
    command: Callable[[int], int],
    params: Callable[[int], tuple[float, ...]],
    pause_s: float = 0.0,
) -> dict[str, float | int]:
    """``samples`` COMMAND_LONG -> COMMAND_ACK round trips (after WARMUP), ms percentiles."""
    rtts: list[float] = []
    lost = 0
    for i in range(samples + WARMUP):
        cmd = command(i)

        def is_ack(e: Event, c: int = cmd) -> bool:
            return isinstance(e, CommandAck) and e.command == c

        with link.subscribe(is_ack) as sub:
            t0 = time.perf_counter()
            await link.send(link.encoder.command_long(cmd, params(i)))
            ev = await sub.get(1.0)
            dt = time.perf_counter() - t0
        if ev is None:
            lost += 1
        elif i >= WARMUP:
            rtts.append(dt * 1e3)
        if pause_s > 0:
            await asyncio.sleep(pause_s)
    rtts.sort()
    nan = float("nan")
    return {
        "samples": len(rtts),
        "lost": lost,
        "p50_ms": statistics.median(rtts) if rtts else nan,
        "p99_ms": rtts[min(len(rtts) - 1, int(0.99 * len(rtts)))] if rtts else nan,
        "max_ms": rtts[-1] if rtts else nan,
    }


async def bench_rtt(samples: int) -> dict[str, float | int]:
    proc = subprocess.Popen([sys.executable, "-c", ECHO_PEER], stdout=subprocess.PIPE, text=True)
    try:
        assert proc.stdout is not None
        port = int(proc.stdout.readline())
        link = await open_link(ConnectionSpec("udpout", "127.0.0.1", port))
        try:
            # MAV_CMD_USER_1.. style ids (PX4 would ignore them); the peer echoes param1
            res = await _round_trips(link, samples, lambda i: 31000 + i % 1000, lambda i: (float(i % 256),))
            await link.send(link.encoder.command_long(0xFFFF))
        finally:
            await link.close()
    finally:
        try:
            proc.wait(timeout=2)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
    return res


def _free_udp_port() -> int:
    import socket

    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sk:
        sk.bind(("127.0.0.1", 0))
        return int(sk.getsockname()[1])


async def bench_rtt_mock(samples: int) -> dict[str, float | int] | None:
    """Round trip through the PX4-like mock (`avc-lander mock`, its own process, full telemetry
    streaming into the same link): COMMAND_LONG REQUEST_MESSAGE(AUTOPILOT_VERSION) -> COMMAND_ACK."""
    import signal

    ours, theirs = _free_udp_port(), _free_udp_port()
    cmd = [
        sys.executable,
        "-c",
        "import sys; from companion.cli import main; sys.exit(main(sys.argv[1:]))",
        "mock",
        "--bind",
        str(theirs),
        "--bind-host",
        "127.0.0.1",
        "--target",
        f"127.0.0.1:{ours}",
        "--quiet",
    ]
    link = await open_link(ConnectionSpec("udpin", "127.0.0.1", ours))
    proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    try:
        if await link.wait_vehicle(30.0) is None:
            err = proc.stderr.read() if proc.poll() is not None and proc.stderr else ""
            print(f"mock did not come up ({err.strip()[:200]})")
            return None
        res = await _round_trips(link, samples, lambda i: 512, lambda i: (148.0,), pause_s=0.002)
        res["messages_decoded_meanwhile"] = link.counters().decoder.decoded
    finally:
        await link.close()
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(timeout=5)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
    return res


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--samples", type=int, default=2000, help="UDP round trips (default 2000)")
    ap.add_argument("--repeat", type=int, default=3, help="decode passes per log, best kept (default 3)")
    ap.add_argument("--json", type=Path, help="also write the figures here")
    ap.add_argument("--no-mock", action="store_true", help="skip the round trip through `avc-lander mock`")
    args = ap.parse_args(argv)
    print(
        f"bench_mavlink on {platform.processor() or platform.machine()}, {os.cpu_count()} CPUs,"
        f" Python {platform.python_version()}"
    )
    rows = bench_decode(args.repeat)
    print(f"\n{'log':34} {'msgs':>7} {'MB':>5} {'decode s':>9} {'msgs/s':>9} {'pymavlink-only msgs/s':>22}")
    for r in rows:
        print(
            f"{r['log']!s:34} {r['messages']:7d} {r['MB']:5.2f} {r['decoder_s']:9.3f} {r['msgs_per_s']:9.0f}"
            f" {r['pymavlink_parse_msgs_per_s']:22.0f}"
        )
    rtt = asyncio.run(bench_rtt(args.samples))
    print(
        f"\nUDP loopback round trip (Link COMMAND_LONG -> echo peer process -> COMMAND_ACK -> Link), "
        f"{rtt['samples']} samples, {rtt['lost']} lost:\n"
        f"  p50 {rtt['p50_ms']:.3f} ms   p99 {rtt['p99_ms']:.3f} ms   max {rtt['max_ms']:.3f} ms"
    )
    mock = None if args.no_mock else asyncio.run(bench_rtt_mock(min(args.samples, 1000)))
    if mock is not None:
        print(
            f"\nUDP loopback round trip through `avc-lander mock` (REQUEST_MESSAGE -> COMMAND_ACK while its"
            f" telemetry streams), {mock['samples']} samples, {mock['lost']} lost:\n"
            f"  p50 {mock['p50_ms']:.3f} ms   p99 {mock['p99_ms']:.3f} ms   max {mock['max_ms']:.3f} ms"
        )
    if args.json:
        args.json.write_text(json.dumps({"decode": rows, "udp_rtt": rtt, "mock_rtt": mock}, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
