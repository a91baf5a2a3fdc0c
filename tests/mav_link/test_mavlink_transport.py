"""Real MAVLink bytes over real UDP sockets on loopback (and a pty for serial): peer learning,
heartbeat, malformed datagrams, signing with an unsigned intruder, slow consumer, .tlog recording,
replay behind the same interface, and PX4 commands against a scripted PX4 peer."""

from __future__ import annotations

import asyncio
import itertools
import os
import select
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mavlink2

from mav_link import px4_commands as px4cmd
from mav_link.codec import DecoderConfig
from mav_link.connection import ConnectionSpec
from mav_link.px4_commands import CommandCancelled, CommandRejected, CommandTimeout
from mav_link.px4_modes import Px4MainMode
from mav_link.states import CommandAck, StatusText
from mav_link.testkit import Px4Packer
from mav_link.transport import Link, LinkClosed, TlogReplayLink, UdpLink, open_link, start_heartbeat

KEY = bytes.fromhex("a5" * 32)
DATA = Path(__file__).parents[2] / "sitl_tests" / "data"
LOCAL_ANY = ConnectionSpec("udpin", host="127.0.0.1", port=0)


class FakePx4(asyncio.DatagramProtocol):
    """A scripted PX4 peer on a real UDP socket: records what it receives (decoded by pymavlink)
    and answers COMMAND_LONG with the results ``policy(cmd_msg)`` returns."""

    def __init__(self, signing_key: bytes | None = None):
        self.rx = mavlink2.MAVLink(None)
        self.rx.robust_parsing = True
        if signing_key is not None:
            from mav_link.signing import setup_signing

            setup_signing(self.rx, signing_key)
        self.packer = Px4Packer(1, 1, signing_key=signing_key)
        self.received: list[Any] = []
        self.addr: tuple[str, int] | None = None
        self.policy: Callable[[Any], list[int]] = lambda m: [0]
        self.transport: asyncio.DatagramTransport | None = None

    def connection_made(self, transport: Any) -> None:
        self.transport = transport

    def datagram_received(self, data: bytes, addr: Any) -> None:
        self.addr = addr
        for m in self.rx.parse_buffer(data) or []:
            self.received.append(m)
            if m.get_type() == "COMMAND_LONG":
                for result in self.policy(m):
                    self.send(self.packer.command_ack(m.command, result, m.get_srcSystem(), 191))

    def send(self, data: bytes, to: tuple[str, int] | None = None) -> None:
        assert self.transport is not None
        self.transport.sendto(data, to or self.addr)

    def close(self) -> None:
        if self.transport is not None:
            self.transport.close()

    def of_type(self, t: str) -> list[Any]:
        return [m for m in self.received if m.get_type() == t]


async def fake_px4(signing_key: bytes | None = None) -> tuple[FakePx4, tuple[str, int]]:
    loop = asyncio.get_running_loop()
    transport, proto = await loop.create_datagram_endpoint(
        lambda: FakePx4(signing_key), local_addr=("127.0.0.1", 0)
    )
    return proto, transport.get_extra_info("sockname")[:2]


async def udp_link(spec: ConnectionSpec | str, *args: Any, **kw: Any) -> UdpLink:
    link = await open_link(spec, *args, **kw)
    assert isinstance(link, UdpLink)
    return link


def arr(a: np.ndarray | None) -> np.ndarray:
    assert a is not None
    return a


async def raw_socket() -> asyncio.DatagramTransport:
    transport, _ = await asyncio.get_running_loop().create_datagram_endpoint(
        asyncio.DatagramProtocol, local_addr=("127.0.0.1", 0)
    )
    return transport


async def until(cond: Callable[[], bool], timeout_s: float = 5.0) -> None:
    deadline = time.monotonic() + timeout_s
    while not cond():
        assert time.monotonic() < deadline, "condition not reached"
        await asyncio.sleep(0.005)


@pytest.mark.asyncio
async def test_udpin_learns_peer_decodes_and_replies() -> None:
    link = await udp_link(LOCAL_ANY)
    assert isinstance(link, UdpLink) and isinstance(link, Link)
    px4, _ = await fake_px4()
    try:
        await link.send(link.encoder.heartbeat())  # no peer yet: dropped and counted
        assert link.counters().send_dropped_no_peer == 1
        target = link.local_address
        p = px4.packer
        for pkt in (
            p.heartbeat(Px4MainMode.OFFBOARD),
            p.local_position_ned(1, 2, -3),
            p.attitude_quaternion((1, 0, 0, 0)),
        ):
            px4.send(pkt, target)
        await until(lambda: link.vehicle is not None and link.vehicle.q_enu_flu_wxyz is not None)
        st = link.vehicle
        assert st is not None and st.mode_name == "OFFBOARD" and st.armed and st.has_kinematics
        assert np.allclose(arr(st.pos_enu_m), [2, 1, 3])
        assert st.age_s(link.now_s()) < 5.0
        assert link.counters().peer is not None
        await link.send(link.encoder.heartbeat())
        await until(lambda: len(px4.of_type("HEARTBEAT")) == 1)
        hb = px4.of_type("HEARTBEAT")[0]
        assert (hb.get_srcSystem(), hb.get_srcComponent(), hb.type, hb.autopilot) == (1, 191, 18, 8)
        c = link.counters()
        assert c.datagrams_in == 3 and c.datagrams_out == 1 and c.decoder.decoded == 3
    finally:
        px4.close()
        await link.close()


@pytest.mark.asyncio
async def test_udpout_and_heartbeat_task() -> None:
    px4, addr = await fake_px4()
    link = await open_link(f"udpout://{addr[0]}:{addr[1]}")
    task = start_heartbeat(link, period_s=0.02)
    try:
        await until(lambda: len(px4.of_type("HEARTBEAT")) >= 3)
        # and PX4's reply comes back to the udpout link's ephemeral port
        px4.send(px4.packer.heartbeat(Px4MainMode.AUTO, 3))
        await until(lambda: link.vehicle is not None)
        assert link.vehicle is not None and link.vehicle.mode_name == "AUTO.LOITER"
        seqs = [m.get_seq() for m in px4.of_type("HEARTBEAT")[:3]]
        assert [(b - a) % 256 for a, b in itertools.pairwise(seqs)] == [1, 1]
    finally:
        px4.close()
        task.cancel()
        await link.close()


@pytest.mark.asyncio
async def test_malformed_datagrams_counted_and_dropped() -> None:
    link = await udp_link(LOCAL_ANY)
    sock = await raw_socket()
    try:
        p = Px4Packer()
        good = p.local_position_ned(1, 2, -3)
        bad_crc = bytearray(good)
        bad_crc[-1] ^= 0x55
        target = link.local_address
        for dg in (
            b"\x00" * 40,
            good[:-5],
            bytes(bad_crc),
            os.urandom(3) + b"\xfd",
            Px4Packer(77).local_position_ned(9, 9, 9),
        ):
            sock.sendto(dg, target)
        sock.sendto(good, target)
        await until(lambda: link.counters().datagrams_in == 6)
        c = link.counters().decoder
        assert c.bad_data >= 1 and c.truncated >= 2 and c.bad_crc == 1 and c.foreign_system == 1
        assert c.decoded == 2 and c.applied == 1
        st = link.vehicle
        assert st is not None and np.allclose(arr(st.pos_enu_m), [2, 1, 3])
    finally:
        sock.close()
        await link.close()


@pytest.mark.asyncio
async def test_signing_rejects_unsigned_intruder() -> None:
    link = await udp_link(LOCAL_ANY, signing_key=KEY)
    px4, _ = await fake_px4(signing_key=KEY)
    intruder = await raw_socket()
    try:
        target = link.local_address
        # the intruder speaks first: it must not become the peer we reply to
        intruder.sendto(Px4Packer(1).heartbeat(), target)
        await until(lambda: link.counters().datagrams_in == 1)
        assert link.counters().peer is None
        px4.send(px4.packer.local_position_ned(1, 2, -3), target)
        await until(lambda: link.vehicle is not None)
        assert px4.transport is not None
        assert link.peer == tuple(px4.transport.get_extra_info("sockname")[:2])
        # unsigned spoof of PX4's own system id, and a wrongly signed one, from another socket
        intruder.sendto(Px4Packer(1).local_position_ned(50, 50, 50), target)
        wrong = Px4Packer(1, signing_key=bytes(32))
        intruder.sendto(wrong.local_position_ned(60, 60, 60), target)
        await until(lambda: link.counters().datagrams_in == 4)
        c = link.counters().decoder
        assert c.bad_signature == 3 and c.decoded == 1
        st = link.vehicle
        assert st is not None and np.allclose(arr(st.pos_enu_m), [2, 1, 3])
        # our outgoing messages are signed and verify with the key
        await link.send(link.encoder.heartbeat())
        await until(lambda: len(px4.of_type("HEARTBEAT")) == 1)
        assert px4.rx.signing.goodsig_count == 1 and px4.rx.signing.badsig_count == 0
    finally:
        px4.close()
        intruder.close()
        await link.close()


@pytest.mark.asyncio
async def test_slow_consumer_sees_latest_state_and_bounded_events() -> None:
    link = await udp_link(LOCAL_ANY, event_queue_len=16)
    sock = await raw_socket()
    try:
        p = Px4Packer()
        target = link.local_address
        n_text = 100
        for i in range(n_text):
            sock.sendto(p.local_position_ned(float(i), 0, 0), target)
            sock.sendto(p.statustext(6, f"msg {i}"), target)
            if i % 20 == 19:  # let the link take them off the socket (the kernel buffer is finite)
                await until(lambda i=i: link.counters().datagrams_in == 2 * (i + 1))
        sock.sendto(p.local_position_ned(1234.0, 0, 0), target)
        await until(
            lambda: (
                link.vehicle is not None
                and link.vehicle.pos_enu_m is not None
                and link.vehicle.pos_enu_m[1] == 1234.0
            )
        )
        # the consumer did not read while all that arrived: the state is the newest one ...
        assert link.counters().decoder.decoded == 2 * n_text + 1  # loopback lost nothing
        got: list[StatusText] = []
        while (ev := await link.recv(timeout_s=0.05)) is not None:
            assert isinstance(ev, StatusText)
            got.append(ev)
        # ... and the event queue stayed bounded, keeping the newest, counting what it dropped
        assert len(got) == 16
        assert link.counters().events_dropped == n_text - 16
        assert [e.text for e in got] == [f"msg {i}" for i in range(n_text - 16, n_text)]
    finally:
        sock.close()
        await link.close()


@pytest.mark.asyncio
async def test_tlog_records_both_directions(tmp_path: Path) -> None:
    path = tmp_path / "rec.tlog"
    px4, _ = await fake_px4()
    link = await udp_link(LOCAL_ANY, tlog_path=path)
    try:
        target = link.local_address
        px4.send(px4.packer.local_position_ned(1, 2, -3), target)
        px4.send(px4.packer.heartbeat() + px4.packer.attitude_quaternion((1, 0, 0, 0)), target)  # 2 in 1
        await until(lambda: link.counters().decoder.decoded == 3)
        await link.send(link.encoder.heartbeat())
        await link.send(link.encoder.attitude_target([1, 0, 0, 0], 0.5))
    finally:
        px4.close()
        await link.close()
    conn = mavutil.mavlink_connection(str(path))
    msgs = []
    while (m := conn.recv_match()) is not None:
        msgs.append((m.get_type(), m.get_srcSystem(), m.get_srcComponent()))
    conn.close()
    assert msgs == [
        ("LOCAL_POSITION_NED", 1, 1),
        ("HEARTBEAT", 1, 1),
        ("ATTITUDE_QUATERNION", 1, 1),
        ("HEARTBEAT", 1, 191),
        ("SET_ATTITUDE_TARGET", 1, 191),
    ]


@pytest.mark.asyncio
async def test_two_links_record_into_one_tlog_and_only_the_owner_closes_it(tmp_path: Path) -> None:
    """The carrier on a link of its own (PX4's two-instance layout) is recorded in the vehicle
    link's .tlog, so a replay of it has the carrier (the carrier system id 2 here)."""
    path = tmp_path / "both.tlog"
    lander, _ = await fake_px4()
    carrier, _ = await fake_px4()
    carrier.packer = Px4Packer(sysid=2)
    cfg = DecoderConfig(vehicle_system_id=1, carrier_system_id=2)
    veh = await udp_link(LOCAL_ANY, cfg, tlog_path=path)
    car = await udp_link(LOCAL_ANY, cfg, decoder=veh.decoder, tlog_path=veh.tlog_writer)
    try:
        lander.send(lander.packer.local_position_ned(1, 2, -3), veh.local_address)
        carrier.send(carrier.packer.local_position_ned(4, 5, -6), car.local_address)
        await until(lambda: veh.counters().datagrams_in == 1 and car.counters().datagrams_in == 1)
        await car.close()  # not the owner: the file stays open for the vehicle link
        lander.send(lander.packer.heartbeat(), veh.local_address)
        await until(lambda: veh.counters().datagrams_in == 2)
    finally:
        lander.close()
        carrier.close()
        await veh.close()
    conn = mavutil.mavlink_connection(str(path))
    msgs = []
    while (m := conn.recv_match()) is not None:
        msgs.append((m.get_type(), m.get_srcSystem()))
    conn.close()
    assert sorted(msgs) == sorted([("LOCAL_POSITION_NED", 1), ("LOCAL_POSITION_NED", 2), ("HEARTBEAT", 1)])


@pytest.mark.asyncio
async def test_tlog_replay_behind_the_same_interface() -> None:
    """The link-loss log through the Link interface: the consumer polls the latest state as the
    replay runs (it yields every 64 records) and drains the event queue."""
    path = DATA / "px4_sih_link_loss.tlog"
    link = await open_link(f"tlog:{path}")
    assert isinstance(link, TlogReplayLink) and isinstance(link, Link)
    acks: list[int] = []
    modes: list[tuple[str, float]] = []
    t0: float | None = None
    try:
        while True:
            try:
                ev = await link.recv(timeout_s=0.0)
            except LinkClosed:
                break
            if isinstance(ev, CommandAck):
                acks.append(ev.command)
            v = link.vehicle
            if v is not None:
                t0 = t0 if t0 is not None else v.time_s
                if not modes or modes[-1][0] != v.mode_name:
                    modes.append((v.mode_name, v.time_s - t0))
            await asyncio.sleep(0)
        await asyncio.wait_for(link.finished.wait(), 30)
    finally:
        await link.close()
    # what the log's README describes: OFFBOARD; setpoints stop at 16.5 s, PX4 fails over to RTL
    # (no RC); setpoints resume, OFFBOARD again; AUTO.LAND; disarmed (heartbeat says OFFBOARD)
    names = [m for m, _ in modes if m != "UNKNOWN"]
    assert names == ["AUTO.LOITER", "OFFBOARD", "AUTO.RTL", "OFFBOARD", "AUTO.LAND", "OFFBOARD"]
    t_rtl = dict((m, t) for m, t in reversed(modes))["AUTO.RTL"]
    assert 16.5 < t_rtl < 19.0  # 1 Hz heartbeat after the 17.78 s failsafe
    assert acks.count(176) >= 2 and 400 in acks  # set-mode and arm acknowledged
    st = link.vehicle
    assert st is not None and st.has_kinematics and not st.armed
    assert link.records == 16637
    assert link.counters().decoder.unknown_msgid > 0
    # replay clock: recorded time, so ages are meaningful
    assert 0 <= st.age_s(link.now_s()) < 1.0
    with pytest.raises(LinkClosed):
        await link.send(link.encoder.heartbeat())


@pytest.mark.asyncio
async def test_tlog_replay_at_recorded_speed_is_paced() -> None:
    """At speed 10, 2 s of log may not go by in less than 0.2 s (a lower bound: a loaded machine
    can only make it slower; as fast as possible it takes ~0.05 s)."""
    link = await open_link(
        ConnectionSpec("tlog", path=str(DATA / "px4_sih_offboard_attitude.tlog")), replay_speed=10.0
    )
    assert isinstance(link, TlogReplayLink)
    try:
        t0 = time.monotonic()
        first = await link.wait_vehicle(5.0)
        assert first is not None
        rec0 = first.time_s
        await until(lambda: link.now_s() - rec0 >= 2.0, timeout_s=30.0)
        assert time.monotonic() - t0 >= 2.0 / 10 * 0.95
        assert not link.finished.is_set()
    finally:
        await link.close()


@pytest.mark.asyncio
async def test_a_replay_behind_its_pace_still_lets_the_loop_run() -> None:
    """A computer that decodes slower than the pace asks (here: 1 ms per record at speed 1000,
    ~40x behind) is never early, so the pacing never sleeps: the replay must still yield, or it
    runs to the end of the log before any other task sees one record (CI on a slow machine: the
    paced-replay test's poll found the replay finished)."""
    link = await open_link(
        ConnectionSpec("tlog", path=str(DATA / "px4_sih_offboard_attitude.tlog")), replay_speed=1000.0
    )
    assert isinstance(link, TlogReplayLink)
    ingest = link._ingest

    def slow_ingest(data: bytes, t_s: float) -> None:
        time.sleep(0.001)
        ingest(data, t_s)

    link._ingest = slow_ingest  # type: ignore[method-assign]
    seen: list[int] = []
    try:
        for _ in range(20):
            await asyncio.sleep(0)
            seen.append(link.records)
        assert not link.finished.is_set()
        assert 0 < seen[-1] < 2000, seen  # the loop ran between batches of records
        assert len(set(seen)) > 5, seen
    finally:
        await link.close()


# ------------------------------------------------------------------ PX4 commands
@pytest.mark.asyncio
async def test_set_mode_twice_acked_like_px4() -> None:
    px4, addr = await fake_px4()
    px4.policy = lambda m: [0, 0]  # PX4 answers DO_SET_MODE with two identical ACKs
    link = await open_link(f"udpout://{addr[0]}:{addr[1]}")
    try:
        ack = await px4cmd.set_offboard(link, timeout_s=2.0)
        assert isinstance(ack, CommandAck) and ack.accepted and ack.command == 176
        await px4cmd.set_hold(link, timeout_s=2.0)
        await px4cmd.set_land(link, timeout_s=2.0)
        cmds = px4.of_type("COMMAND_LONG")
        got = [(m.command, m.param1, m.param2, m.param3, m.target_system, m.target_component) for m in cmds]
        assert got == [(176, 1, 6, 0, 1, 1), (176, 1, 4, 3, 1, 1), (176, 1, 4, 6, 1, 1)]
        assert all(m.get_srcComponent() == 191 for m in cmds)
    finally:
        px4.close()
        await link.close()


@pytest.mark.asyncio
async def test_arm_denied_raises_with_result_code() -> None:
    px4, addr = await fake_px4()
    px4.policy = lambda m: [2]  # MAV_RESULT_DENIED
    link = await open_link(f"udpout://{addr[0]}:{addr[1]}")
    try:
        with pytest.raises(CommandRejected) as info:
            await px4cmd.arm(link, timeout_s=2.0)
        assert info.value.result == 2 and info.value.result_name == "DENIED" and info.value.command == 400
        assert len(px4.of_type("COMMAND_LONG")) == 1  # a rejection is an answer: no retry
    finally:
        px4.close()
        await link.close()


@pytest.mark.asyncio
async def test_ack_to_another_requester_is_not_taken_for_ours() -> None:
    """A ground station on the same link arms too: PX4's ACK to it (target 255/190) must not
    answer our command; PX4's answer to us (1/191) does."""
    px4, addr = await fake_px4()
    px4.policy = lambda m: []
    link = await open_link(f"udpout://{addr[0]}:{addr[1]}")
    try:
        task = asyncio.create_task(px4cmd.arm(link, timeout_s=5.0, retries=0))
        await until(lambda: len(px4.of_type("COMMAND_LONG")) == 1)
        px4.send(px4.packer.command_ack(400, 0, target_system=255, target_component=190))
        px4.send(px4.packer.command_ack(400, 2))  # to us: denied
        with pytest.raises(CommandRejected) as info:
            await asyncio.wait_for(task, 10.0)
        assert info.value.result == 2
    finally:
        px4.close()
        await link.close()


@pytest.mark.asyncio
async def test_command_retries_then_times_out() -> None:
    px4, addr = await fake_px4()
    px4.policy = lambda m: []  # silent
    link = await open_link(f"udpout://{addr[0]}:{addr[1]}")
    try:
        with pytest.raises(CommandTimeout) as info:
            await px4cmd.disarm(link, timeout_s=0.05, retries=2)
        assert info.value.attempts == 3
        await until(lambda: len(px4.of_type("COMMAND_LONG")) == 3)
        assert [m.confirmation for m in px4.of_type("COMMAND_LONG")] == [0, 1, 2]
        assert all(m.param1 == 0 for m in px4.of_type("COMMAND_LONG"))
    finally:
        px4.close()
        await link.close()


@pytest.mark.asyncio
async def test_a_command_no_longer_wanted_is_not_re_sent() -> None:
    """``still_wanted`` turning False before a re-send ends the command (CommandCancelled) with
    only the first send on the wire: a HOLD lost in a link gap must not reach PX4 after the
    mission took the vehicle back."""
    px4, addr = await fake_px4()
    px4.policy = lambda m: []  # silent
    link = await open_link(f"udpout://{addr[0]}:{addr[1]}")
    asked: list[int] = []

    def still_wanted() -> bool:
        asked.append(1)
        return False

    try:
        with pytest.raises(CommandCancelled) as info:
            await px4cmd.set_hold(link, timeout_s=0.05, retries=2, still_wanted=still_wanted)
        assert info.value.attempts == 1 and asked == [1]
        await asyncio.sleep(0.1)
        assert [m.confirmation for m in px4.of_type("COMMAND_LONG")] == [0]
    finally:
        px4.close()
        await link.close()


@pytest.mark.asyncio
async def test_command_answered_on_retry_and_in_progress() -> None:
    px4, addr = await fake_px4()
    # first attempt ignored; second answered IN_PROGRESS then ACCEPTED
    px4.policy = lambda m: [] if m.confirmation == 0 else [5, 0]
    link = await open_link(f"udpout://{addr[0]}:{addr[1]}")
    try:
        ack = await px4cmd.arm(link, timeout_s=0.2, retries=3)
        assert ack.accepted and ack.command == 400
        assert [m.confirmation for m in px4.of_type("COMMAND_LONG")] == [0, 1]
    finally:
        px4.close()
        await link.close()


# ------------------------------------------------------------------ serial (pty)
@pytest.mark.asyncio
async def test_serial_link_over_a_pty() -> None:
    import serial  # noqa: F401  (pyserial: installed with MAVProxy; the link needs it)

    master, slave = os.openpty()
    try:
        link = await open_link(f"serial://{os.ttyname(slave)}:921600")
        try:
            p = Px4Packer()
            data = p.heartbeat() + p.local_position_ned(1, 2, -3)
            for i in range(0, len(data), 11):  # a byte stream: frames split anywhere
                os.write(master, data[i : i + 11])
            await until(lambda: link.vehicle is not None and link.vehicle.pos_enu_m is not None)
            assert link.vehicle is not None and link.vehicle.mode_name == "OFFBOARD"
            await link.send(link.encoder.heartbeat())
            rx = mavlink2.MAVLink(None)
            out: list[Any] = []
            deadline = time.monotonic() + 5.0
            while not out and time.monotonic() < deadline:  # bounded wait for the whole frame
                if select.select([master], [], [], 0.1)[0]:
                    out += rx.parse_buffer(os.read(master, 1024)) or []
            assert [(m.get_type(), m.get_srcComponent()) for m in out] == [("HEARTBEAT", 191)]
        finally:
            await link.close()
    finally:
        os.close(master)
        os.close(slave)


@pytest.mark.asyncio
async def test_serial_port_gone_is_counted_once_not_spun_on() -> None:
    master, slave = os.openpty()
    try:
        link = await open_link(f"serial://{os.ttyname(slave)}:921600")
        try:
            os.close(master)  # the other end goes away: reads fail (EIO)
            master = -1
            await until(lambda: link.counters().recv_errors >= 1)
            await asyncio.sleep(0.1)  # a dwell: the loop must not keep hitting the dead fd
            assert link.counters().recv_errors == 1
        finally:
            await link.close()
    finally:
        if master >= 0:
            os.close(master)
        os.close(slave)


def test_udp_bind_error_is_clear() -> None:
    async def go() -> None:
        a = await udp_link(LOCAL_ANY)
        try:
            host, port = a.local_address
            from planning.errors import InputError

            with pytest.raises(InputError, match="cannot open"):
                await open_link(f"udpin://{host}:{port}")
        finally:
            await a.close()

    asyncio.run(go())


def test_decoder_config_passes_through() -> None:
    async def go() -> None:
        link = await udp_link(LOCAL_ANY, DecoderConfig(vehicle_system_id=5, carrier_system_id=6))
        try:
            assert link.encoder.system_id == 5 and link.encoder.component_id == 191
            assert link.decoder.config.carrier_system_id == 6
        finally:
            await link.close()

    asyncio.run(go())


@pytest.mark.asyncio
async def test_tlog_write_failure_never_breaks_the_receive_path() -> None:
    """Recording to a full disk (/dev/full: every flush fails with ENOSPC): records are lost and
    counted, every datagram is still decoded and the state stays current."""
    link = await udp_link(LOCAL_ANY, tlog_path="/dev/full")
    sock = await raw_socket()
    try:
        p = Px4Packer()
        for i in range(100):
            sock.sendto(p.local_position_ned(float(i), 0, 0), link.local_address)
            if i % 20 == 19:
                await until(lambda i=i: link.counters().datagrams_in == i + 1)
        await until(lambda: link.counters().datagrams_in == 100)
        c = link.counters()
        assert c.decoder.decoded == 100 and c.tlog_write_errors >= 1
        assert link.vehicle is not None and arr(link.vehicle.pos_enu_m)[1] == 99.0
    finally:
        sock.close()
        await link.close()


@pytest.mark.asyncio
async def test_a_backlog_is_drained_in_one_loop_iteration_so_the_state_is_the_newest() -> None:
    """PX4's onboard link sends ~400 datagrams/s. asyncio's datagram transport reads one datagram
    per loop iteration, so a control tick that holds the loop for 12 ms let the kernel queue grow
    and the state lag by seconds (genuine PX4 SIH). Our reader drains the socket: 150 datagrams
    queued while the loop was busy are all decoded in the next single iteration, and the vehicle
    state is the last one sent."""
    link = await udp_link(LOCAL_ANY)
    sock = await raw_socket()
    try:
        p = Px4Packer()
        sock.sendto(p.heartbeat(), link.local_address)
        await until(lambda: link.counters().datagrams_in == 1)
        for i in range(150):  # the loop is not running meanwhile: they wait in the kernel
            sock.sendto(p.local_position_ned(float(i), 0, 0), link.local_address)
        await asyncio.sleep(0)  # one loop iteration
        await asyncio.sleep(0)
        c = link.counters()
        assert c.datagrams_in == 151 and c.decoder.decoded == 151
        assert c.max_read_batch >= 150
        assert link.vehicle is not None and arr(link.vehicle.pos_enu_m)[1] == 149.0
    finally:
        sock.close()
        await link.close()
