"""Links: one asyncio interface over UDP, serial and .tlog replay, with the codec underneath.

A :class:`Link` keeps the *latest* vehicle and carrier state (a slow consumer never falls behind:
it just sees the newest) and a bounded queue of discrete events (COMMAND_ACK, STATUSTEXT; the
oldest is dropped and counted when full). Everything received and sent can be recorded to a .tlog.
Malformed input is counted by the codec and dropped; nothing raises out of the receive path.

Clocks: ``now_s()`` is ``time.monotonic()`` on live links and the recorded time on a replay; states
carry times on the same clock, so ``state.age_s(link.now_s())`` works everywhere.
"""

from __future__ import annotations

import asyncio
import contextlib
import socket
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol, runtime_checkable

from mav_link.codec import Decoder, DecoderConfig, DecoderCounters, Encoder, MAVLinkMessage
from mav_link.connection import ConnectionSpec, parse_connection
from mav_link.states import CarrierState, Event, VehicleState
from mav_link.tlog import TlogWriter, iter_tlog
from planning.errors import InputError

EVENT_QUEUE_LEN = 256
MAX_DATAGRAMS_PER_READ = 512  # one readable event drains at most this many (about 1 s of PX4 traffic)


class LinkClosed(Exception):
    """The link was closed (or the replay reached its end) and no queued event is left."""


@dataclass(frozen=True, slots=True)
class LinkCounters:
    """Transport-level counts plus a snapshot of the decoder's."""

    datagrams_in: int
    datagrams_out: int
    bytes_out: int
    send_dropped_no_peer: int
    send_dropped_backpressure: int
    send_errors: int
    events_dropped: int
    peer: str | None
    decoder: DecoderCounters
    tlog_write_errors: int = 0  # records lost because the .tlog could not be written
    recv_errors: int = 0  # reads that failed (serial port gone, ...)
    max_read_batch: int = 0  # most datagrams one read drained (UDP): a backlog the loop caught up


@runtime_checkable
class Link(Protocol):
    """What the service sees, whatever is underneath (UDP, serial, .tlog replay)."""

    encoder: Encoder
    decoder: Decoder

    @property
    def vehicle(self) -> VehicleState | None: ...

    @property
    def carrier(self) -> CarrierState | None: ...

    def now_s(self) -> float: ...

    async def recv(self, timeout_s: float | None = None) -> Event | None: ...

    async def wait_vehicle(self, timeout_s: float | None = None) -> VehicleState | None: ...

    async def wait_for(self, predicate: Callable[[Event], bool], timeout_s: float | None) -> Event | None: ...

    def subscribe(self, predicate: Callable[[Event], bool], maxsize: int = 64) -> Subscription: ...

    async def send(self, msg: MAVLinkMessage) -> None: ...

    def counters(self) -> LinkCounters: ...

    async def close(self) -> None: ...


async def _pop(
    q: deque[Event], ready: asyncio.Event, closed: Callable[[], bool], timeout_s: float | None
) -> Event | None:
    """Oldest event of ``q``, waiting (on ``ready``) at most ``timeout_s`` (None: forever) for one;
    None on timeout; LinkClosed once ``closed()`` and nothing is left."""
    deadline = None if timeout_s is None else time.monotonic() + timeout_s
    while not q:
        if closed():
            raise LinkClosed()
        ready.clear()
        remaining = None if deadline is None else deadline - time.monotonic()
        if remaining is not None and remaining <= 0:
            return None
        try:
            await asyncio.wait_for(ready.wait(), remaining)
        except TimeoutError:
            return None
    return q.popleft()


class Subscription:
    """Every event matching ``predicate`` from subscription on, in a bounded queue (oldest dropped,
    counted in ``dropped``). Use as a context manager so it unsubscribes."""

    def __init__(self, link: _LinkBase, predicate: Callable[[Event], bool], maxsize: int):
        self._link = link
        self.predicate = predicate
        self._q: deque[Event] = deque()
        self._maxsize = max(1, maxsize)
        self._ready = asyncio.Event()
        self.dropped = 0

    def _offer(self, ev: Event) -> None:
        try:
            hit = self.predicate(ev)
        except Exception:  # a bad predicate must not break the link's receive path
            return
        if hit:
            if len(self._q) >= self._maxsize:
                self._q.popleft()
                self.dropped += 1
            self._q.append(ev)
            self._ready.set()

    async def get(self, timeout_s: float | None) -> Event | None:
        """Next matching event, None on timeout (or when the link closed)."""
        try:
            return await _pop(self._q, self._ready, lambda: self._link._closed, timeout_s)
        except LinkClosed:
            return None

    def close(self) -> None:
        if self in self._link._subs:
            self._link._subs.remove(self)
        self._ready.set()

    def __enter__(self) -> Subscription:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class _LinkBase:
    """Shared machinery: decoder, encoder, latest states, bounded event queue, waiters, tlog."""

    def __init__(
        self,
        config: DecoderConfig | None,
        system_id: int | None,
        component_id: int,
        signing_key: bytes | None,
        tlog_path: str | Path | TlogWriter | None,
        event_queue_len: int,
        decoder: Decoder | None = None,
    ):
        # a shared decoder lets a carrier on a link of its own land in the same states
        self.decoder = decoder or Decoder(config or DecoderConfig(), signing_key=signing_key)
        self.config = self.decoder.config
        sid = system_id if system_id is not None else (self.config.vehicle_system_id or 1)
        self.encoder = Encoder(sid, component_id, signing_key=signing_key)
        self._events: deque[Event] = deque()
        self._event_queue_len = max(1, event_queue_len)
        self._event_ready = asyncio.Event()
        self._subs: list[Subscription] = []
        # a TlogWriter is shared with the link that owns it (one .tlog for both links, closed by
        # its owner); a path opens one of our own
        self._owns_tlog = not isinstance(tlog_path, TlogWriter)
        self._tlog = tlog_path if isinstance(tlog_path, TlogWriter) else None
        if tlog_path is not None and self._tlog is None:
            self._tlog = TlogWriter(tlog_path)  # type: ignore[arg-type]
        self._closed = False
        self._datagrams_in = 0
        self._datagrams_out = 0
        self._bytes_out = 0
        self._send_no_peer = 0
        self._send_backpressure = 0
        self._send_errors = 0
        self._recv_errors = 0
        self._events_dropped = 0
        self._max_read_batch = 0

    # ------------------------------------------------------------------ state access
    @property
    def vehicle(self) -> VehicleState | None:
        return self.decoder.vehicle

    @property
    def carrier(self) -> CarrierState | None:
        return self.decoder.carrier

    def now_s(self) -> float:
        return time.monotonic()

    def _peer_str(self) -> str | None:
        return None

    def counters(self) -> LinkCounters:
        return LinkCounters(
            datagrams_in=self._datagrams_in,
            datagrams_out=self._datagrams_out,
            bytes_out=self._bytes_out,
            send_dropped_no_peer=self._send_no_peer,
            send_dropped_backpressure=self._send_backpressure,
            send_errors=self._send_errors,
            events_dropped=self._events_dropped,
            peer=self._peer_str(),
            decoder=self.decoder.counters.copy(),
            tlog_write_errors=0 if self._tlog is None else self._tlog.write_errors,
            recv_errors=self._recv_errors,
            max_read_batch=self._max_read_batch,
        )

    # ------------------------------------------------------------------ receive path
    def _ingest(self, data: bytes, now_s: float, stream: bool = False, wall_s: float | None = None) -> None:
        """Decode and distribute; never raises (the codec counts what it cannot use)."""
        self._datagrams_in += 1
        if self._tlog is not None:
            self._tlog.write_frames(data, wall_s)
        events = self.decoder.feed_stream(data, now_s) if stream else self.decoder.feed_datagram(data, now_s)
        for ev in events:
            if not isinstance(ev, VehicleState | CarrierState):
                if len(self._events) >= self._event_queue_len:
                    self._events.popleft()
                    self._events_dropped += 1
                self._events.append(ev)
                self._event_ready.set()
            for sub in tuple(self._subs):
                sub._offer(ev)

    def subscribe(self, predicate: Callable[[Event], bool], maxsize: int = 64) -> Subscription:
        """Receive every event (state updates included) matching predicate from now on."""
        sub = Subscription(self, predicate, maxsize)
        self._subs.append(sub)
        return sub

    async def recv(self, timeout_s: float | None = None) -> Event | None:
        """Next discrete event (CommandAck, StatusText), None on timeout; LinkClosed at the end."""
        return await _pop(self._events, self._event_ready, lambda: self._closed, timeout_s)

    async def wait_for(self, predicate: Callable[[Event], bool], timeout_s: float | None) -> Event | None:
        """First event (state updates included) received from now on that satisfies predicate."""
        with self.subscribe(predicate, maxsize=1) as sub:
            return await sub.get(timeout_s)

    async def wait_vehicle(self, timeout_s: float | None = None) -> VehicleState | None:
        """The next vehicle state update (None on timeout)."""
        ev = await self.wait_for(lambda e: isinstance(e, VehicleState), timeout_s)
        return ev if isinstance(ev, VehicleState) else None

    # ------------------------------------------------------------------ send path
    def _transmit(self, data: bytes) -> bool:
        raise NotImplementedError

    async def send(self, msg: MAVLinkMessage) -> None:
        """Pack with our ids (and signature), record, transmit. Drops (counted) with no peer yet."""
        if self._closed:
            raise LinkClosed()
        data = self.encoder.pack(msg)
        if self._transmit(data):
            self._datagrams_out += 1
            self._bytes_out += len(data)
            if self._tlog is not None:
                self._tlog.write(data)

    async def close(self) -> None:
        self._closed = True
        self._event_ready.set()
        for sub in tuple(self._subs):
            sub.close()
        if self._tlog is not None and self._owns_tlog:
            self._tlog.close()

    @property
    def tlog_writer(self) -> TlogWriter | None:
        """This link's recorder, to share with another link (``open_link(..., tlog_path=it)``)."""
        return self._tlog


class UdpLink(_LinkBase):
    """UDP endpoint. ``udpin``: bind, learn the peer from the first datagram holding an accepted
    message, reply to it (like PX4's onboard link, it then stays).
    ``udpout``: send to the given address from an ephemeral port, receive the replies.

    The socket is read through the event loop's reader and **drained** each time it is readable
    (up to ``MAX_DATAGRAMS_PER_READ``), not one datagram per loop iteration as asyncio's datagram
    transport reads: PX4's onboard link sends about 400 datagrams/s, and with a control tick of
    12 ms (a slow or busy companion computer) the loop iterated too rarely to keep up, so the
    kernel queue grew and the vehicle state the NMPC read was 0.3-1.5 s old (genuine PX4 SIH,
    2026-12-18: the vehicle climbed 6 m and oscillated for 50 s). Sends never block: a full kernel
    buffer drops the datagram and counts it (``send_dropped_backpressure``)."""

    def __init__(self, spec: ConnectionSpec, **kw: Any):
        super().__init__(**kw)
        if spec.kind not in ("udpin", "udpout"):
            raise InputError(f"not a UDP connection: {spec}")
        self.spec = spec
        self.peer: tuple[str, int] | None = None if spec.kind == "udpin" else (spec.host, spec.port)
        self._sock: socket.socket | None = None

    async def _open(self) -> None:
        loop = asyncio.get_running_loop()
        try:
            infos = await loop.getaddrinfo(self.spec.host, self.spec.port, type=socket.SOCK_DGRAM)
            family, _, proto, _, addr = infos[0]
            sock = socket.socket(family, socket.SOCK_DGRAM, proto)
        except (OSError, IndexError) as exc:
            raise InputError(f"cannot open {self.spec}: {getattr(exc, 'strerror', None) or exc}") from exc
        try:
            sock.setblocking(False)
            if self.spec.kind == "udpin":
                sock.bind(addr)
            else:
                sock.connect(addr)
                self.peer = (str(addr[0]), int(addr[1]))
        except OSError as exc:
            sock.close()
            raise InputError(f"cannot open {self.spec}: {exc.strerror or exc}") from exc
        self._sock = sock
        loop.add_reader(sock.fileno(), self._on_readable)

    @property
    def local_address(self) -> tuple[str, int]:
        assert self._sock is not None
        host, port = self._sock.getsockname()[:2]
        return str(host), int(port)

    def _peer_str(self) -> str | None:
        return None if self.peer is None else f"{self.peer[0]}:{self.peer[1]}"

    def _on_readable(self) -> None:
        """Drain what the kernel holds (bounded, so a flood cannot starve the control tick)."""
        sock = self._sock
        if sock is None:
            return
        n = 0
        while n < MAX_DATAGRAMS_PER_READ:
            try:
                data, addr = sock.recvfrom(65535)
            except (BlockingIOError, InterruptedError):
                break
            except OSError:  # e.g. ICMP port unreachable on a connected socket: the peer is not up
                self._send_errors += 1
                break
            n += 1
            self._on_datagram(data, addr)
        self._max_read_batch = max(self._max_read_batch, n)

    def _on_datagram(self, data: bytes, addr: tuple[Any, int]) -> None:
        applied = self.decoder.counters.applied
        self._ingest(data, time.monotonic())
        # learn the peer from the first datagram that carried a message we accepted (so junk,
        # foreign ids or, with signing, unsigned intruders cannot capture the reply address)
        if self.peer is None and self.decoder.counters.applied > applied:
            self.peer = (str(addr[0]), int(addr[1]))

    def _transmit(self, data: bytes) -> bool:
        sock = self._sock
        if sock is None or self._closed:
            self._send_errors += 1
            return False
        if self.peer is None:
            self._send_no_peer += 1
            return False
        try:
            if self.spec.kind == "udpout":
                sock.send(data)
            else:
                sock.sendto(data, self.peer)
        except (BlockingIOError, InterruptedError):
            self._send_backpressure += 1  # the kernel is not taking more: drop, stay bounded
            return False
        except OSError:
            self._send_errors += 1
            return False
        return True

    async def close(self) -> None:
        if self._sock is not None:
            with contextlib.suppress(Exception):
                asyncio.get_running_loop().remove_reader(self._sock.fileno())
            self._sock.close()
            self._sock = None
        await super().close()


class SerialLink(_LinkBase):
    """Serial port (pyserial, non-blocking, read through the event loop's reader)."""

    def __init__(self, spec: ConnectionSpec, **kw: Any):
        super().__init__(**kw)
        self.spec = spec
        self._port: Any = None

    async def _open(self) -> None:
        try:
            import serial  # pyserial
        except ImportError:
            raise InputError(
                "serial links need pyserial: install it with `.venv/bin/pip install pyserial`"
            ) from None
        try:
            self._port = serial.Serial(self.spec.device, self.spec.baud, timeout=0, write_timeout=0)
        except (serial.SerialException, OSError, ValueError) as exc:
            raise InputError(f"cannot open {self.spec}: {exc}") from exc
        asyncio.get_running_loop().add_reader(self._port.fileno(), self._on_readable)

    def _peer_str(self) -> str | None:
        return self.spec.device

    def _on_readable(self) -> None:
        try:
            data = self._port.read(4096)
        except Exception:  # port gone (USB unplugged): stop reading rather than spin on the fd
            self._recv_errors += 1
            with contextlib.suppress(Exception):
                asyncio.get_running_loop().remove_reader(self._port.fileno())
            return
        if data:
            self._ingest(bytes(data), time.monotonic(), stream=True)

    def _transmit(self, data: bytes) -> bool:
        try:
            self._port.write(data)
        except Exception:
            self._send_errors += 1
            return False
        return True

    async def close(self) -> None:
        if self._port is not None:
            with contextlib.suppress(Exception):
                asyncio.get_running_loop().remove_reader(self._port.fileno())
            self._port.close()
        await super().close()


class TlogReplayLink(_LinkBase):
    """A recorded .tlog as an input source. ``speed=None``: as fast as possible (yielding to the
    event loop every 64 records); ``speed=1.0``: recorded pace (2.0 twice as fast). Sent messages
    are packed and counted (and recorded if a tlog is set) but go nowhere."""

    def __init__(self, path: str | Path, speed: float | None = None, **kw: Any):
        super().__init__(**kw)
        self.path = Path(path)
        if not self.path.is_file():
            raise InputError(f"tlog {self.path} does not exist")
        if speed is not None and not speed > 0:
            raise InputError(f"replay speed must be > 0, got {speed}")
        self.speed = speed
        self._now = 0.0
        self._task: asyncio.Task[None] | None = None
        self.finished = asyncio.Event()
        self.records = 0

    async def _open(self) -> None:
        self._task = asyncio.create_task(self._run())

    def now_s(self) -> float:
        return self._now

    async def _run(self) -> None:
        t0_rec: float | None = None
        t0_mono = time.monotonic()
        try:
            for rec in iter_tlog(self.path):
                if t0_rec is None:
                    t0_rec = rec.t_s
                delay = 0.0
                if self.speed is not None:
                    delay = t0_mono + (rec.t_s - t0_rec) / self.speed - time.monotonic()
                if delay > 0:
                    await asyncio.sleep(delay)
                elif self.records % 64 == 0:
                    # as fast as possible, or behind the recorded pace (a busy or slow computer
                    # decodes slower than speed x the log's rate): yield all the same, or the
                    # replay runs to its end before anything else in the loop sees a record
                    await asyncio.sleep(0)
                if self._closed:
                    break
                self._now = max(self._now, rec.t_s)
                self.records += 1
                self._ingest(rec.data, self._now)
        finally:
            self.finished.set()
            self._closed = True
            self._event_ready.set()

    def _transmit(self, data: bytes) -> bool:
        return True

    async def close(self) -> None:
        await super().close()
        if self._task is not None and not self._task.done():
            self._task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await self._task


async def open_link(
    connection: str | ConnectionSpec,
    config: DecoderConfig | None = None,
    *,
    system_id: int | None = None,
    component_id: int = 191,
    signing_key: bytes | None = None,
    tlog_path: str | Path | TlogWriter | None = None,
    replay_speed: float | None = None,
    event_queue_len: int = EVENT_QUEUE_LEN,
    decoder: Decoder | None = None,
) -> UdpLink | SerialLink | TlogReplayLink:
    """Open a link from a connection string (see mav_link.connection). ``system_id``: our source
    system id (default: the configured vehicle's, as PX4 expects of its companion). ``decoder``:
    share another link's decoder (e.g. the carrier on its own radio link); ``tlog_path``: a file to
    record to, or another link's ``tlog_writer`` to record both links into one .tlog."""
    spec = parse_connection(connection) if isinstance(connection, str) else connection
    kw: dict[str, Any] = dict(
        config=config,
        system_id=system_id,
        component_id=component_id,
        signing_key=signing_key,
        tlog_path=tlog_path,
        event_queue_len=event_queue_len,
        decoder=decoder,
    )
    link: UdpLink | SerialLink | TlogReplayLink
    if spec.kind in ("udpin", "udpout"):
        link = UdpLink(spec, **kw)
    elif spec.kind == "serial":
        link = SerialLink(spec, **kw)
    else:
        link = TlogReplayLink(spec.path, speed=replay_speed, **kw)
    await link._open()
    return link


async def run_heartbeat(link: Link, period_s: float = 1.0) -> None:
    """Send the companion HEARTBEAT (ONBOARD_CONTROLLER, component 191) every period_s until
    cancelled or the link closes."""
    while True:
        try:
            await link.send(link.encoder.heartbeat())
        except LinkClosed:
            return
        await asyncio.sleep(period_s)


def start_heartbeat(link: Link, period_s: float = 1.0) -> asyncio.Task[None]:
    """run_heartbeat as a task (cancel it to stop)."""
    return asyncio.create_task(run_heartbeat(link, period_s))
