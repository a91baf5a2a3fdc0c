"""UDP edge of the mock: real MAVLink 2 bytes on a real socket, paced in real time.

Like PX4 SITL's onboard link it binds one local port (default 14580), sends everything to a
configured target (default 127.0.0.1:14540) and also to every peer that has sent it something in
the last :data:`PEER_TIMEOUT_S` seconds (e.g. MAVSDK bound elsewhere). The carrier (system 2)
shares that link, or has one of its own (own port, own target). An optional GCS link (PX4 SITL's
18570 -> 14550) carries the lander's HEARTBEAT and STATUSTEXT and, while ``MAV_1_FORWARD`` is 1,
what the companion sends that is not addressed to the autopilot alone (STATUSTEXT,
NAMED_VALUE_FLOAT, HEARTBEAT while ``MAV_HB_FORW_EN`` is 1: PX4's forwarding rule, measured on
SITL), byte for byte; what the GCS sends only makes it a peer (a read-only ground station view).
All behaviour lives in the sans-I/O :class:`~mav_link.mock.px4_behaviour.MockWorld`; this module
only moves bytes and time.

Incoming datagrams are split and checked by the codec's frame parser
(:meth:`mav_link.codec.Decoder.parse_frames`: pymavlink's ``common`` dialect, robust parsing, a
partial frame never carried into the next datagram); anything malformed is counted there by kind
(bad CRC, truncated, unknown id, junk) and dropped, never raised.
"""

from __future__ import annotations

import asyncio
import contextlib
import math
import signal
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from mav_link.codec import Decoder, DecoderCounters, Encoder
from mav_link.mock.px4_behaviour import CARRIER_SYSID, LANDER_SYSID, MockWorld, OutMsg
from mav_link.mock.truth import TruthRecorder

PEER_TIMEOUT_S = 10.0
MAX_PEERS = 16


@dataclass
class ServerStats:
    """Counters and timing of one server run."""

    datagrams_in: int = 0
    rx: DecoderCounters = field(default_factory=DecoderCounters)  # frames: decoded / bad by kind
    handler_errors: int = 0  # exceptions caught around MockWorld.handle (a bug if not 0)
    datagrams_out: int = 0
    send_errors: int = 0
    sim_time_s: float = 0.0
    wall_time_s: float = 0.0
    cpu_world_s: float = 0.0
    max_lag_s: float = 0.0
    types_in: dict[str, int] = field(default_factory=dict)

    @property
    def realtime_factor_capacity(self) -> float:
        """Sim seconds the world could simulate per CPU second spent on it."""
        return self.sim_time_s / self.cpu_world_s if self.cpu_world_s > 0 else math.inf

    def summary(self) -> str:
        return (
            f"sim {self.sim_time_s:.1f} s in {self.wall_time_s:.1f} s wall; world CPU "
            f"{self.cpu_world_s:.2f} s (capacity {self.realtime_factor_capacity:.1f}x real time); "
            f"max lag {self.max_lag_s * 1000:.1f} ms; in: {self.datagrams_in} datagrams, "
            f"{self.rx.decoded} messages, {self.rx.bad_crc} bad CRC, {self.rx.truncated} truncated, "
            f"{self.rx.bad_data} junk, {self.rx.unknown_msgid} unknown id, "
            f"{self.handler_errors} handler errors; out: {self.datagrams_out} datagrams, "
            f"{self.send_errors} send errors"
        )


def _addr(a: tuple[str, int] | None) -> str:
    return "none" if a is None else f"{a[0]}:{a[1]}"


class _Encoder:
    """One codec :class:`~mav_link.codec.Encoder` per (system, component): own sequence numbers."""

    def __init__(self) -> None:
        self._encs: dict[tuple[int, int], Encoder] = {}

    def encode(self, out: OutMsg) -> bytes:
        key = (out.src_system, out.src_component)
        enc = self._encs.get(key)
        if enc is None:
            enc = self._encs[key] = Encoder(out.src_system, out.src_component)
        return enc.pack(out.msg)


class _Endpoint(asyncio.DatagramProtocol):
    """One UDP link of the mock: its socket, its configured target and the peers it has heard."""

    def __init__(self, server: MockServer, target: tuple[str, int] | None) -> None:
        self.server = server
        self.target = target
        self.peers: dict[tuple[str, int], float] = {}  # address -> last heard (monotonic s)
        self.transport: asyncio.DatagramTransport | None = None

    def connection_made(self, transport: Any) -> None:
        self.transport = transport

    def datagram_received(self, data: bytes, addr: tuple[str, int]) -> None:
        if addr not in self.peers and len(self.peers) >= MAX_PEERS:
            del self.peers[min(self.peers, key=lambda a: self.peers[a])]
        self.peers[addr] = time.monotonic()
        self.server.on_datagram(data, addr)

    def error_received(self, exc: Exception) -> None:  # e.g. ICMP port unreachable
        self.server.stats.send_errors += 1

    def destinations(self) -> list[tuple[str, int]]:
        now = time.monotonic()
        for a in [a for a, t in self.peers.items() if now - t > PEER_TIMEOUT_S]:
            del self.peers[a]
        dests = list(self.peers)
        if self.target is not None and self.target not in self.peers:
            dests.append(self.target)
        return dests


class _GcsEndpoint(_Endpoint):
    """The GCS link: learns its peers, hands nothing to the world."""

    def datagram_received(self, data: bytes, addr: tuple[str, int]) -> None:
        if addr not in self.peers and len(self.peers) >= MAX_PEERS:
            del self.peers[min(self.peers, key=lambda a: self.peers[a])]
        self.peers[addr] = time.monotonic()


_GCS_TYPES = frozenset({"HEARTBEAT", "STATUSTEXT"})  # what the lander itself sends to the GCS link


class MockServer:
    """Runs a :class:`MockWorld` on UDP in (scaled) real time: one link for both systems, or the
    carrier (system 2) on a link of its own (``carrier_bind``/``carrier_target``), as a carrier
    with its own radio would be."""

    def __init__(
        self,
        world: MockWorld,
        bind: tuple[str, int],
        target: tuple[str, int] | None,
        *,
        speed: float = 1.0,
        duration_s: float | None = None,
        log: Callable[[str], None] | None = None,
        tlog: Any = None,
        carrier_bind: tuple[str, int] | None = None,
        carrier_target: tuple[str, int] | None = None,
        gcs_bind: tuple[str, int] | None = None,
        gcs_target: tuple[str, int] | None = None,
        truth: TruthRecorder | None = None,
    ) -> None:
        """``tlog``: an object with ``write_frames(data, t_s)`` and ``close()`` (e.g.
        :class:`mav_link.tlog.TlogWriter`) that records every datagram in and out. ``truth``: a
        :class:`mav_link.mock.truth.TruthRecorder` sampled after every world step (the lander's
        true position at the monotonic instant of the world's time).
        ``carrier_bind``: give the carrier its own socket (sending to ``carrier_target`` and its
        peers); None: the carrier shares the lander's link (as by default). ``gcs_bind``: a GCS
        link (sending to ``gcs_target`` and its peers), see the module docstring."""
        if not (math.isfinite(speed) and speed > 0):
            raise ValueError("speed must be > 0")
        if carrier_target is not None and carrier_bind is None:
            raise ValueError("carrier_target needs carrier_bind (the carrier's own socket)")
        self.world = world
        self.bind = bind
        self.target = target
        self.carrier_bind = carrier_bind
        self.speed = speed
        self.duration_s = duration_s
        self.stats = ServerStats()
        self._tlog = tlog
        self.truth = truth
        self._log = log or (lambda s: print(s, file=sys.stderr, flush=True))
        self._enc = _Encoder()
        self._frames = Decoder()  # only its frame parser and counters are used
        self.stats.rx = self._frames.counters
        self._lander_link = _Endpoint(self, target)
        self._carrier_link = self._lander_link if carrier_bind is None else _Endpoint(self, carrier_target)
        self.gcs_bind = gcs_bind
        self._gcs_link: _Endpoint | None = None if gcs_bind is None else _GcsEndpoint(self, gcs_target)
        self.gcs_bound: tuple[str, int] | None = None
        self.forwarded_to_gcs = 0
        self._stop = asyncio.Event()
        self.ready = asyncio.Event()  # set once the sockets are bound (see ``bound``)
        self.bound: tuple[str, int] = bind
        self.carrier_bound: tuple[str, int] | None = None  # the carrier's own socket, once bound
        self._t0_wall = 0.0
        self._sim_offset = 0.0

    # time ---------------------------------------------------------------------------------------
    def sim_now(self) -> float:
        return (time.monotonic() - self._t0_wall) * self.speed + self._sim_offset

    def stop(self) -> None:
        self._stop.set()

    # input --------------------------------------------------------------------------------------
    def on_datagram(self, data: bytes, addr: tuple[str, int]) -> None:
        """Handle one datagram from ``addr`` (on either link): replies go out by source system."""
        st = self.stats
        st.datagrams_in += 1
        if self._tlog is not None:
            self._tlog.write_frames(data)
        now = self.sim_now()
        outs: list[OutMsg] = []
        for m in self._frames.parse_frames(data):  # never raises; counts what it drops
            t = m.get_type()
            st.types_in[t] = st.types_in.get(t, 0) + 1
            if self._gcs_link is not None:
                self._forward_to_gcs(m)
            try:
                outs += self.world.handle(m, now)
            except Exception as exc:  # a bug must not kill the link: count and log it
                st.handler_errors += 1
                self._log(f"mock: error handling {t}: {exc!r}")
        self._send(outs)

    def _forward_to_gcs(self, m: Any) -> None:
        """PX4's rule (Mavlink::forward_message): not for the autopilot alone; HEARTBEAT only with
        MAV_HB_FORW_EN."""
        if self._gcs_link is None or self._gcs_link.transport is None:
            return
        if self.world.params["MAV_1_FORWARD"] != 1:
            return
        if m.get_type() == "HEARTBEAT" and self.world.params["MAV_HB_FORW_EN"] != 1:
            return
        if (getattr(m, "target_system", 0), getattr(m, "target_component", 0)) == (LANDER_SYSID, 1):
            return
        buf = bytes(m.get_msgbuf())
        for d in self._gcs_link.destinations():
            try:
                self._gcs_link.transport.sendto(buf, d)
                self.forwarded_to_gcs += 1
            except OSError:
                self.stats.send_errors += 1

    # output -------------------------------------------------------------------------------------
    def _send(self, outs: list[OutMsg]) -> None:
        if not outs:
            return
        dests: dict[int, list[tuple[str, int]]] = {}
        for o in outs:
            link = self._carrier_link if o.src_system == CARRIER_SYSID else self._lander_link
            if link.transport is None:
                continue
            try:
                buf = self._enc.encode(o)
            except Exception as exc:  # a message that cannot be packed is a bug: log, go on
                self._log(f"mock: cannot encode {o.msg.get_type()}: {exc!r}")
                continue
            if self._tlog is not None:
                self._tlog.write(buf)
            links = [link]
            gcs = self._gcs_link
            if gcs is not None and o.src_system == LANDER_SYSID and o.msg.get_type() in _GCS_TYPES:
                links.append(gcs)
            for ln in links:
                if ln.transport is None:
                    continue
                if id(ln) not in dests:
                    dests[id(ln)] = ln.destinations()
                for d in dests[id(ln)]:
                    try:
                        ln.transport.sendto(buf, d)
                        self.stats.datagrams_out += 1
                    except OSError:
                        self.stats.send_errors += 1

    # main loop ----------------------------------------------------------------------------------
    async def run(self) -> ServerStats:
        loop = asyncio.get_running_loop()
        await loop.create_datagram_endpoint(lambda: self._lander_link, local_addr=self.bind)
        assert self._lander_link.transport is not None
        self.bound = self._lander_link.transport.get_extra_info("sockname")[:2]
        if self.carrier_bind is not None:
            try:
                await loop.create_datagram_endpoint(lambda: self._carrier_link, local_addr=self.carrier_bind)
            except OSError:
                self._lander_link.transport.close()
                raise
            assert self._carrier_link.transport is not None
            self.carrier_bound = self._carrier_link.transport.get_extra_info("sockname")[:2]
        if self._gcs_link is not None and self.gcs_bind is not None:
            gcs = self._gcs_link
            await loop.create_datagram_endpoint(lambda: gcs, local_addr=self.gcs_bind)
            assert gcs.transport is not None
            self.gcs_bound = gcs.transport.get_extra_info("sockname")[:2]
        self.ready.set()
        for sig in (signal.SIGINT, signal.SIGTERM):
            with contextlib.suppress(NotImplementedError, RuntimeError, ValueError):
                loop.add_signal_handler(sig, self.stop)
        self._log(f"mock: bound udp {_addr(self.bound)}, target {_addr(self.target)}, speed {self.speed}x")
        if self.carrier_bound is not None:
            self._log(
                f"mock: carrier (system {CARRIER_SYSID}) on its own link: bound udp "
                f"{_addr(self.carrier_bound)}, target {_addr(self._carrier_link.target)}"
            )
        if self.gcs_bound is not None:
            tgt = self._gcs_link.target if self._gcs_link is not None else None
            self._log(f"mock: GCS link: bound udp {_addr(self.gcs_bound)}, target {_addr(tgt)}")
        self._t0_wall = time.monotonic()
        t_start_wall = self._t0_wall
        tick_wall = 0.002
        try:
            while not self._stop.is_set():
                now = self.sim_now()
                if self.duration_s is not None and now >= self.duration_s:
                    now = self.duration_s
                c0 = time.process_time()
                outs = self.world.advance(now)
                self.stats.cpu_world_s += time.process_time() - c0
                if self.truth is not None:  # sim_now's inverse at the world's time
                    t_mono = self._t0_wall + (self.world.t_s - self._sim_offset) / self.speed
                    self.truth.sample(t_mono, self.world.vehicle.true_state)
                self._send(outs)
                lag = self.sim_now() - self.world.t_s
                self.stats.max_lag_s = max(self.stats.max_lag_s, lag / self.speed)
                if lag > 0.5 * self.speed:  # cannot keep up: drop the time rather than spiral
                    self._sim_offset -= lag
                    self._log(f"mock: falling behind real time by {lag:.2f} s sim; time skipped")
                if self.duration_s is not None and self.world.t_s >= self.duration_s - 1e-6:
                    break
                await asyncio.sleep(tick_wall)
        finally:
            for sig in (signal.SIGINT, signal.SIGTERM):
                with contextlib.suppress(NotImplementedError, RuntimeError, ValueError):
                    loop.remove_signal_handler(sig)
            links = (self._lander_link, self._carrier_link, self._gcs_link)
            for link in {id(x): x for x in links if x is not None}.values():
                if link.transport is not None:
                    link.transport.close()
            if self._tlog is not None:
                self._tlog.close()
            self.stats.sim_time_s = self.world.t_s
            self.stats.wall_time_s = time.monotonic() - t_start_wall
        return self.stats
