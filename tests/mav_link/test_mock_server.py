"""The mock's UDP edge on real loopback sockets, and the ``avc-lander mock`` command line."""

from __future__ import annotations

import asyncio
import itertools
import json
import random
import signal
import socket
import subprocess
import sys
import time
from collections import Counter
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as m

from mav_link.mock.px4_behaviour import MockConfig, MockWorld
from mav_link.mock.server import MockServer
from mav_link.mock.vehicle import Disturbances
from planning.scenario import load_scenario

REPO = Path(__file__).resolve().parents[2]


class _Collector(asyncio.DatagramProtocol):
    def __init__(self) -> None:
        self.parser = m.MAVLink(None)
        self.parser.robust_parsing = True
        self.msgs: list[Any] = []

    def datagram_received(self, data: bytes, addr: tuple[str, int]) -> None:
        self.msgs += [x for x in (self.parser.parse_buffer(data) or []) if x.get_type() != "BAD_DATA"]


def _valid(msg: Any, sysid: int = 1, compid: int = 191) -> bytes:
    tx = m.MAVLink(None, srcSystem=sysid, srcComponent=compid)
    buf: bytes = msg.pack(tx)
    return buf


@pytest.mark.asyncio
async def test_udp_telemetry_answers_peers_and_counts_malformed_input() -> None:
    loop = asyncio.get_running_loop()
    target_t, target = await loop.create_datagram_endpoint(_Collector, local_addr=("127.0.0.1", 0))
    peer_t, peer = await loop.create_datagram_endpoint(_Collector, local_addr=("127.0.0.1", 0))
    world = MockWorld(MockConfig(disturbances=Disturbances.none(), start_on_ground=True))
    server = MockServer(
        world, ("127.0.0.1", 0), target_t.get_extra_info("sockname")[:2], duration_s=2.0, log=lambda s: None
    )
    task = asyncio.create_task(server.run())
    try:
        await asyncio.wait_for(server.ready.wait(), 5.0)
        dest = server.bound
        good = _valid(m.MAVLink_command_long_message(1, 1, 512, 0, 148, 0, 0, 0, 0, 0, 0))
        bad_crc = bytearray(good)
        bad_crc[-1] ^= 0xFF
        peer_t.sendto(b"\xfd\x09garbage-not-mavlink", dest)
        peer_t.sendto(bytes(bad_crc), dest)
        peer_t.sendto(good[:7], dest)  # truncated
        peer_t.sendto(random.Random(3).randbytes(300), dest)  # seeded: no chance frame
        peer_t.sendto(good, dest)  # a real request from a peer that is not the target
        stats = await asyncio.wait_for(task, 10.0)
    finally:
        if not task.done():
            server.stop()
            await task
        target_t.close()
        peer_t.close()
    # the peer that talked to the mock got its answer, from system 1 component 1
    answers = [x for x in peer.msgs if x.get_type() in ("AUTOPILOT_VERSION", "COMMAND_ACK")]
    assert [x.get_type() for x in answers][:2] == ["AUTOPILOT_VERSION", "COMMAND_ACK"]
    assert {(x.get_srcSystem(), x.get_srcComponent()) for x in answers} == {(1, 1)}
    # the target got the full telemetry set from both systems, at PX4's rates
    c = Counter((x.get_srcSystem(), x.get_type()) for x in target.msgs)
    assert c[(1, "HEARTBEAT")] >= 2 and c[(2, "HEARTBEAT")] >= 2
    assert c[(1, "ATTITUDE")] == pytest.approx(100 * stats.sim_time_s, rel=0.1)
    assert c[(2, "ODOMETRY")] == pytest.approx(30 * stats.sim_time_s, rel=0.1)
    # one sequence counter per system: on loopback the carrier's seq numbers step by exactly one
    seqs = [x.get_seq() for x in target.msgs if x.get_srcSystem() == 2]
    assert len(seqs) > 100
    assert all((b - a) % 256 == 1 for a, b in itertools.pairwise(seqs))
    # malformed input was counted by kind, nothing raised, the valid request was handled
    rx = stats.rx
    assert rx.bad_crc >= 1 and rx.truncated >= 1 and rx.bad_data + rx.bad_crc + rx.unknown_msgid >= 2
    assert stats.datagrams_in == 5
    assert rx.decoded == 1 and stats.types_in == {"COMMAND_LONG": 1} and stats.handler_errors == 0
    assert stats.sim_time_s == pytest.approx(2.0, abs=0.01)


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _mock_cmd(*extra: str) -> list[str]:
    return [sys.executable, "-m", "companion.cli", "mock", "--bind-host", "127.0.0.1", *extra]


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_cli_streams_and_stops_cleanly_on_signal(sig: signal.Signals) -> None:
    rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    rx.bind(("127.0.0.1", 0))
    rx.settimeout(15.0)
    port = rx.getsockname()[1]
    proc = subprocess.Popen(
        _mock_cmd("--bind", str(_free_port()), "--target", f"127.0.0.1:{port}", "--quiet"),
        cwd=REPO,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        data, _ = rx.recvfrom(4096)  # telemetry flows
        parser = m.MAVLink(None)
        parser.robust_parsing = True
        assert any(x.get_type() != "BAD_DATA" for x in parser.parse_buffer(data) or [])
        proc.send_signal(sig)  # telemetry flows, so the signal handlers are installed
        _, err = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()  # reaps it and closes the pipes
        rx.close()
    assert proc.returncode == 0, err
    assert "mock: stopped" in err and "capacity" in err


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (["--speed", "0"], "--speed"),
        (["--scenario", "no-such-scenario"], "no-such-scenario"),
        (["--hover-thrust", "nan"], "--hover-thrust"),
        (["--target", "127.0.0.1:99999"], "port"),
        (["--drag", "-1"], "--drag"),
        (["--carrier-origin-offset", "1,2"], "E,N,U"),
        (["--truth-log", "/nonexistent-folder/TRUTH.json"], "--truth-log /nonexistent-folder/TRUTH.json"),
    ],
)
def test_cli_bad_input_is_one_clear_error(args: list[str], needle: str) -> None:
    r = subprocess.run(
        _mock_cmd("--bind", str(_free_port()), *args), cwd=REPO, capture_output=True, text=True, timeout=60
    )
    assert r.returncode == 2
    assert needle in r.stderr
    assert "Traceback" not in r.stderr


def test_cli_carrier_port_in_use_is_one_clear_error() -> None:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as held:
        held.bind(("127.0.0.1", 0))
        busy = str(held.getsockname()[1])
        r = subprocess.run(
            _mock_cmd("--bind", str(_free_port()), "--carrier-bind", busy, "--duration", "1"),
            cwd=REPO,
            capture_output=True,
            text=True,
            timeout=60,
        )
    assert r.returncode == 2 and "cannot bind" in r.stderr and busy in r.stderr
    assert "Traceback" not in r.stderr


def _paper1_for(duration_s: float, *extra: str) -> subprocess.CompletedProcess[str]:
    """The mock CLI on paper-1 for ``duration_s`` of sim time at 2x, sending to a free port."""
    return subprocess.run(
        _mock_cmd(
            *("--bind", str(_free_port()), "--target", f"127.0.0.1:{_free_port()}"),
            *("--duration", f"{duration_s:g}", "--speed", "2", "--scenario", "paper-1", "--quiet"),
            *extra,
        ),
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=60,
    )


def test_cli_duration_ends_by_itself_and_records_a_tlog(tmp_path: Path) -> None:
    from pymavlink import mavutil

    tlog = tmp_path / "mock.tlog"
    r = _paper1_for(0.5, "--tlog", str(tlog))
    assert r.returncode == 0, r.stderr
    assert "sim 0.5 s" in r.stderr
    conn = mavutil.mavlink_connection(str(tlog), dialect="common")
    seen: Counter[tuple[int, str]] = Counter()
    while (msg := conn.recv_match()) is not None:
        seen[(msg.get_srcSystem(), msg.get_type())] += 1
    conn.close()
    assert seen[(1, "HEARTBEAT")] >= 1 and seen[(2, "HEARTBEAT")] >= 1
    assert seen[(1, "ATTITUDE")] == pytest.approx(50, abs=3)  # 100 Hz for 0.5 s


def test_cli_truth_log_is_the_world_on_the_host_clock(tmp_path: Path) -> None:
    """--truth-log: the lander's true position every 10 ms of time.monotonic() (the host clock, on
    which the world's time runs at --speed), written at exit with what the world saw (no
    touchdown, no crash here: the vehicle stays at the scenario's start, held there by PX4)."""
    truth = tmp_path / "TRUTH.json"
    t_before = time.monotonic()
    r = _paper1_for(0.6, "--truth-log", str(truth))
    t_after = time.monotonic()
    assert r.returncode == 0, r.stderr
    d = json.loads(truth.read_text())
    t = np.asarray(d["t_monotonic_s"])
    pos = np.asarray(d["pos_enu_m"])
    assert t_before < t[0] and t[-1] < t_after  # the host's monotonic clock, as the service's
    assert np.all(np.diff(t) >= 0.01 - 1e-9)  # 10 ms apart on the host clock
    assert 0.3 / 0.015 < len(t) <= 0.3 / 0.01 + 2  # 0.6 s of sim time at 2x: 0.3 s of the host's
    start = load_scenario("paper-1").start_state[0:3]
    assert np.allclose(pos, start, atol=0.05), (pos[0], pos[-1], start)
    assert (d["touchdown"], d["crashed"], d["crash_reason"]) == (False, False, "")


@pytest.mark.asyncio
async def test_carrier_on_a_link_of_its_own_reaches_a_shared_decoder() -> None:
    """Carrier (system 2) on its own socket and target: the lander link carries only system 1,
    the carrier's link only system 2, and a companion with one decoder behind both links sees
    both vehicles; a command to the carrier on its link is answered there."""
    from mav_link import px4_commands as px4
    from mav_link.codec import DecoderConfig
    from mav_link.connection import ConnectionSpec
    from mav_link.states import CarrierState, VehicleState
    from mav_link.transport import UdpLink, open_link

    cfg = DecoderConfig(vehicle_system_id=1, carrier_system_id=2)
    any_port = ConnectionSpec("udpin", host="127.0.0.1", port=0)
    lander = await open_link(any_port, cfg)
    carrier = await open_link(any_port, cfg, decoder=lander.decoder)
    assert isinstance(lander, UdpLink) and isinstance(carrier, UdpLink)
    world = MockWorld(MockConfig(disturbances=Disturbances.none()))
    server = MockServer(
        world,
        ("127.0.0.1", 0),
        lander.local_address,
        duration_s=30.0,
        log=lambda s: None,
        carrier_bind=("127.0.0.1", 0),
        carrier_target=carrier.local_address,
    )
    task = asyncio.create_task(server.run())
    on_lander = lander.subscribe(lambda e: isinstance(e, CarrierState), maxsize=4)
    on_carrier = carrier.subscribe(lambda e: isinstance(e, VehicleState), maxsize=4)
    try:
        await asyncio.wait_for(server.ready.wait(), 10.0)
        assert server.carrier_bound is not None and server.carrier_bound != server.bound
        st = await carrier.wait_for(lambda e: isinstance(e, CarrierState), 10.0)
        assert isinstance(st, CarrierState) and st.system_id == 2
        assert await lander.wait_vehicle(10.0) is not None
        assert lander.carrier is not None  # one decoder behind both links holds both states
        ack = await px4.command_long(carrier, 512, (148.0,), target_system=2, timeout_s=5.0)
        assert ack.system_id == 2 and ack.accepted
        assert lander.peer == server.bound and carrier.peer == server.carrier_bound
        assert await on_lander.get(0.0) is None  # nothing from system 2 on the lander's link
        assert await on_carrier.get(0.0) is None  # nothing from system 1 on the carrier's link
    finally:
        server.stop()
        await asyncio.wait_for(task, 10.0)
        await lander.close()
        await carrier.close()


def test_receive_path_fuzz_never_raises_and_counts_every_frame() -> None:
    """Seeded fuzz of the server's receive path (no socket needed): valid requests, bit flips,
    truncations, junk and runs of datagrams; every frame lands in exactly one counter and the
    world never raised (handler_errors == 0)."""
    rng = random.Random(7)
    world = MockWorld(MockConfig(disturbances=Disturbances.none()))
    server = MockServer(world, ("127.0.0.1", 0), None, log=lambda s: None)
    tx = m.MAVLink(None, srcSystem=1, srcComponent=191)
    valid = [
        m.MAVLink_command_long_message(1, 1, 512, 0, 148, 0, 0, 0, 0, 0, 0),
        m.MAVLink_command_long_message(1, 1, 176, 0, 1, 6, 0, 0, 0, 0, 0),
        m.MAVLink_set_attitude_target_message(0, 1, 1, 7, [1.0, 0.0, 0.0, 0.0], 0, 0, 0, 0.5),
        m.MAVLink_param_request_read_message(1, 1, b"COM_OF_LOSS_T", -1),
        m.MAVLink_ping_message(1, 2, 0, 0),
    ]
    for _ in range(3000):
        pkt = bytearray(rng.choice(valid).pack(tx))
        r = rng.random()
        if r < 0.25:
            pkt[rng.randrange(len(pkt))] ^= 1 << rng.randrange(8)
        elif r < 0.4:
            pkt = pkt[: rng.randrange(len(pkt))]
        elif r < 0.5:
            pkt = bytearray(rng.randbytes(rng.randrange(1, 300)))
        elif r < 0.6:
            pkt += bytes(rng.choice(valid).pack(tx))  # two frames in one datagram
        server.on_datagram(bytes(pkt), ("127.0.0.1", 9))
    rx = server.stats.rx
    assert server.stats.datagrams_in == 3000 and server.stats.handler_errors == 0
    assert rx.internal_errors == 0 and sum(server.stats.types_in.values()) == rx.decoded
    assert rx.decoded > 1500 and rx.bad_crc > 100 and rx.truncated > 100
    assert np.all(np.isfinite(world.vehicle.true_state))


@pytest.mark.asyncio
async def test_late_companion_requests_the_origins_and_switches_to_the_shared_frame() -> None:
    """PX4 sends GPS_GLOBAL_ORIGIN once, at start. A companion that joins later places the carrier
    through HOME_POSITION until it asks both systems for their origins; with them equal the
    carrier comes from its LOCAL_POSITION_NED/ODOMETRY in the shared local frame."""
    from mav_link import px4_commands as px4
    from mav_link.codec import DecoderConfig
    from mav_link.px4_modes import MSG_ID_GPS_GLOBAL_ORIGIN
    from mav_link.states import CarrierState, FrameSource
    from mav_link.transport import UdpLink, open_link

    port = _free_port()
    world = MockWorld(MockConfig(disturbances=Disturbances.none()))
    server = MockServer(world, ("127.0.0.1", 0), ("127.0.0.1", port), duration_s=30.0, log=lambda s: None)
    task = asyncio.create_task(server.run())
    link: UdpLink | None = None
    try:
        await asyncio.wait_for(server.ready.wait(), 10.0)
        deadline = time.monotonic() + 10.0
        while world.t_s < 0.2:  # the boot-time origins went out to nobody
            assert time.monotonic() < deadline
            await asyncio.sleep(0.01)
        opened = await open_link(f"udpin://127.0.0.1:{port}", DecoderConfig(carrier_system_id=2))
        assert isinstance(opened, UdpLink)
        link = opened
        via_home = await link.wait_for(lambda e: isinstance(e, CarrierState), 10.0)
        assert isinstance(via_home, CarrierState) and via_home.frame_source is FrameSource.GLOBAL_VIA_HOME
        assert link.vehicle is not None and link.vehicle.origin is None
        for sysid in (1, 2):
            ack = await px4.request_message(link, MSG_ID_GPS_GLOBAL_ORIGIN, target_system=sysid)
            assert ack.accepted and ack.system_id == sysid
        local = await link.wait_for(
            lambda e: isinstance(e, CarrierState) and e.frame_source is FrameSource.LOCAL_NED, 10.0
        )
        assert isinstance(local, CarrierState)
        carrier_enu_m = world.carrier.position_m(world.t_s)
        assert np.allclose(local.pos_enu_m, carrier_enu_m, atol=0.05)  # static carrier, no noise
    finally:
        server.stop()
        await asyncio.wait_for(task, 10.0)
        if link is not None:
            await link.close()
