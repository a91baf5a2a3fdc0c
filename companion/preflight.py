"""Preflight check logic (sans-I/O): observations of a MAVLink link in, a table of verdicts out.

``avc-lander check`` (companion/cmd_check.py) listens to PX4 for a few seconds, reads parameters
with PARAM_REQUEST_READ and times the planner; everything it saw goes into a :class:`LinkMonitor`
and a parameter dict, and the functions here turn that, plus what the service is configured to
expect (:class:`Expectations`), into :class:`CheckRow` verdicts. No sockets, no clocks, no asyncio:
the caller passes receive times, so every rule is unit-tested with hand-made observations.

Verdicts: OK; INFO (shown, never blocks); WARN (flyable, but look at it); FAIL (blocks a flight:
``avc-lander check`` exits non-zero). Thresholds are tied to what the service does:

* vehicle telemetry older than 0.3 s -> the service requests HOLD: position/attitude under 5 Hz
  would trip that all the time (FAIL), under 20 Hz starves the 50 Hz NMPC (WARN);
* carrier telemetry older than 0.5 s -> ABORT: under 4 Hz FAIL, under 20 Hz WARN;
* PX4 leaves OFFBOARD after COM_OF_LOSS_T without setpoints, then flies COM_OBL_RC_ACT;
* the hover thrust maps newtons to PX4's normalized thrust: an error of dthr at hover is an
  acceleration error of about g * dthr / thr_hover until the in-flight estimator converges.
"""

from __future__ import annotations

import math
import statistics
import struct
from collections import defaultdict
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from enum import Enum
from typing import Any

from companion.config import MAX_TILT_DEG
from planning.model import QuadrotorParams
from tracking.thrust import ThrustMap

# --------------------------------------------------------------------------- verdicts


class Status(Enum):
    OK = "OK"
    INFO = "INFO"
    WARN = "WARN"
    FAIL = "FAIL"


@dataclass(frozen=True, slots=True)
class CheckRow:
    """One line of the preflight table: what was found, what the service expects, how to fix."""

    group: str
    name: str
    status: Status
    found: str
    expected: str
    fix: str = ""

    @property
    def blocks_flight(self) -> bool:
        return self.status is Status.FAIL


def flight_ok(rows: Iterable[CheckRow]) -> bool:
    """True when no row blocks a flight."""
    return not any(r.blocks_flight for r in rows)


def exit_code(rows: Iterable[CheckRow]) -> int:
    """0 when nothing blocks a flight, 1 otherwise."""
    return 0 if flight_ok(rows) else 1


def format_table(rows: Sequence[CheckRow], width: int = 110) -> str:
    """Plain-text table (fits a terminal and the journal); fixes on an indented line below."""
    head = ("STATUS", "CHECK", "FOUND", "EXPECTED")
    cells = [(r.status.value, f"{r.group}: {r.name}", r.found, r.expected) for r in rows]
    w0 = max([len(head[0])] + [len(c[0]) for c in cells])
    w1 = min(40, max([len(head[1])] + [len(c[1]) for c in cells]))
    w2 = min(30, max([len(head[2])] + [len(c[2]) for c in cells]))
    lines = [f"{head[0]:<{w0}}  {head[1]:<{w1}}  {head[2]:<{w2}}  {head[3]}", "-" * width]
    for r, c in zip(rows, cells, strict=True):
        lines.append(f"{c[0]:<{w0}}  {c[1]:<{w1}}  {c[2]:<{w2}}  {c[3]}")
        if r.fix and r.status in (Status.WARN, Status.FAIL):
            lines.append(f"{'':<{w0}}  -> fix: {r.fix}")
    n_fail = sum(r.status is Status.FAIL for r in rows)
    n_warn = sum(r.status is Status.WARN for r in rows)
    lines.append("-" * width)
    if n_fail:
        lines.append(f"NOT READY: {n_fail} check(s) block a flight, {n_warn} warning(s)")
    else:
        lines.append(f"READY: nothing blocks a flight ({n_warn} warning(s))")
    return "\n".join(lines)


def rows_to_json(rows: Sequence[CheckRow]) -> list[dict[str, str]]:
    """JSON-ready list of the rows (for ``--json``)."""
    return [
        {
            "group": r.group,
            "name": r.name,
            "status": r.status.value,
            "found": r.found,
            "expected": r.expected,
            "fix": r.fix,
        }
        for r in rows
    ]


# --------------------------------------------------------------------------- expectations


@dataclass(frozen=True, slots=True)
class Expectations:
    """What the service is configured to expect of the vehicle (companion.config.ServiceConfig and
    the scenario's vehicle, see :func:`expectations_from_config`).

    hover_thrust_normalized: PX4 normalized collective thrust that holds hover (0..1);
    motor_curve_k: PX4 THR_MDL_FAC-like curve of the thrust map; max_tilt_deg: setpoint tilt limit;
    replan_period_s: 1 / the configured replan rate; first_plan_s: after engagement, no usable plan
    within this -> ABORT; planner_start_s: the planner worker must be built and warm within this;
    hold_s: how long the service's setpoints are made safe to be held (``limits.hold_s``, 0 = off).
    """

    vehicle_system_id: int = 1
    carrier_system_id: int | None = 2
    hover_thrust_normalized: float = 0.5
    motor_curve_k: float = 0.0
    max_tilt_deg: float = MAX_TILT_DEG
    vehicle: QuadrotorParams = field(default_factory=QuadrotorParams)
    replan_period_s: float = 0.1
    first_plan_s: float = 3.0
    planner_start_s: float = 60.0
    vehicle_timeout_s: float = 0.3
    carrier_timeout_s: float = 0.5
    setpoint_rate_hz: float = 50.0
    signing: bool = False
    scenario: str = "paper-4"
    hold_s: float = 1.2
    attitude_p_gain: float = 4.0  # vehicle.attitude_p_gain: the attitude lead is 1 / this


def expectations_from_config(cfg: Any, vehicle: QuadrotorParams) -> Expectations:
    """From a companion.config.ServiceConfig (duck-typed here to keep this module I/O-free) and the
    configured scenario's vehicle parameters."""
    return Expectations(
        vehicle_system_id=int(cfg.vehicle.system_id),
        carrier_system_id=int(cfg.carrier.system_id),
        hover_thrust_normalized=float(cfg.vehicle.hover_thrust),
        motor_curve_k=float(cfg.vehicle.motor_curve_k),
        max_tilt_deg=float(cfg.limits.max_tilt_deg),
        vehicle=vehicle,
        replan_period_s=1.0 / float(cfg.rates.replan_hz),
        first_plan_s=float(cfg.timeouts.first_plan_s),
        planner_start_s=float(cfg.timeouts.planner_start_s),
        hold_s=float(cfg.limits.hold_s),
        vehicle_timeout_s=float(cfg.timeouts.vehicle_s),
        carrier_timeout_s=float(cfg.timeouts.carrier_s),
        setpoint_rate_hz=float(cfg.rates.control_hz),
        signing=bool(cfg.signing.key_file),
        scenario=str(cfg.scenario),
        attitude_p_gain=float(cfg.vehicle.attitude_p_gain),
    )


# --------------------------------------------------------------------------- link observations

POSITION_MSGS = ("LOCAL_POSITION_NED", "ODOMETRY")
ATTITUDE_MSGS = ("ATTITUDE_QUATERNION", "ATTITUDE", "ODOMETRY")
CARRIER_POSITION_MSGS = ("LOCAL_POSITION_NED", "ODOMETRY", "GLOBAL_POSITION_INT")

MAV_TYPE_ONBOARD_CONTROLLER = 18
MAV_TYPE_GCS = 6
MAV_AUTOPILOT_PX4 = 12
MAV_AUTOPILOT_INVALID = 8


@dataclass(frozen=True, slots=True)
class Heartbeat:
    system_id: int
    component_id: int
    mav_type: int
    autopilot: int
    base_mode: int
    custom_mode: int
    time_s: float


@dataclass(frozen=True, slots=True)
class TimesyncSample:
    """One TIMESYNC round trip: local send/receive times (s) and the remote clock (s)."""

    sent_s: float
    received_s: float
    remote_s: float

    @property
    def rtt_s(self) -> float:
        return self.received_s - self.sent_s

    @property
    def offset_s(self) -> float:
        """remote clock - local clock, assuming a symmetric path."""
        return self.remote_s - 0.5 * (self.sent_s + self.received_s)


@dataclass(slots=True)
class SeqStats:
    """MAVLink packet sequence of one (system, component): each sender counts 0..255 per packet.
    A forward gap of d > 1 is d - 1 lost packets (frames of ids the dialect does not define, e.g.
    PX4's EVENT, are counted too: they left ~0.6 % gaps in the recorded PX4 SITL logs); d == 0 is
    a duplicate (the same packet by two routes); a backward jump (d >= 128) is out of order, which
    in bulk means two senders share the system id."""

    received: int = 0
    lost: int = 0
    duplicates: int = 0
    backwards: int = 0
    last: int | None = None

    def add(self, seq: int) -> None:
        seq &= 0xFF
        self.received += 1
        if self.last is not None:
            d = (seq - self.last) % 256
            if d == 0:
                self.duplicates += 1
            elif d >= 128:
                self.backwards += 1
            elif d > 1:
                self.lost += d - 1
        self.last = seq

    @property
    def loss_fraction(self) -> float:
        total = self.received + self.lost
        return self.lost / total if total else 0.0


class LinkMonitor:
    """Accumulates what the link delivered: per-system message counts and times, heartbeats,
    TIMESYNC round trips, SYSTEM_TIME, signed frames. Fed by the I/O edge, read by the checks."""

    def __init__(self, autopilot_component_id: int = 1) -> None:
        self.autopilot_component_id = autopilot_component_id
        self.first_s: dict[tuple[int, str], float] = {}
        self.last_s: dict[tuple[int, str], float] = {}
        self.counts: dict[tuple[int, str], int] = defaultdict(int)
        self.system_first_s: dict[int, float] = {}
        self.heartbeats: dict[tuple[int, int], Heartbeat] = {}
        self.signed_frames: dict[int, int] = defaultdict(int)
        self.unsigned_frames: dict[int, int] = defaultdict(int)
        self.timesync: list[TimesyncSample] = []
        self.system_time: tuple[float, float] | None = None  # (remote unix s, local unix s)
        self.status_texts: list[tuple[int, int, str]] = []
        self.end_s: float | None = None
        self.seq: dict[tuple[int, int], SeqStats] = {}

    def on_sequence(self, system_id: int, component_id: int, seq: int) -> None:
        """A frame's sequence number alone (a frame the dialect does not define)."""
        self.seq.setdefault((system_id, component_id), SeqStats()).add(seq)

    def on_message(
        self,
        system_id: int,
        component_id: int,
        msg_type: str,
        now_s: float,
        signed: bool,
        seq: int | None = None,
    ) -> None:
        if seq is not None:
            self.seq.setdefault((system_id, component_id), SeqStats()).add(seq)
        if component_id != self.autopilot_component_id:
            return  # rates and signing are about the autopilot (not e.g. a companion on the system)
        key = (system_id, msg_type)
        self.counts[key] += 1
        self.first_s.setdefault(key, now_s)
        self.system_first_s.setdefault(system_id, now_s)
        self.last_s[key] = now_s
        if signed:
            self.signed_frames[system_id] += 1
        else:
            self.unsigned_frames[system_id] += 1

    def on_heartbeat(self, hb: Heartbeat) -> None:
        self.heartbeats[(hb.system_id, hb.component_id)] = hb

    def on_timesync(self, sample: TimesyncSample) -> None:
        if math.isfinite(sample.rtt_s) and sample.rtt_s >= 0 and math.isfinite(sample.remote_s):
            self.timesync.append(sample)

    def on_system_time(self, remote_unix_s: float, local_unix_s: float) -> None:
        self.system_time = (remote_unix_s, local_unix_s)

    def on_status_text(self, system_id: int, severity: int, text: str) -> None:
        self.status_texts.append((system_id, severity, text))

    def finish(self, end_s: float) -> None:
        """End of the observation window (same clock as the receive times)."""
        self.end_s = end_s

    def window_s(self, system_id: int) -> float:
        """How long the system has been observed: its first message to the end of the window (s)."""
        return 0.0 if self.end_s is None else self.window_s_at(system_id, self.end_s)

    def window_s_at(self, system_id: int, end_s: float) -> float:
        t0 = self.system_first_s.get(system_id)
        return 0.0 if t0 is None else max(0.0, end_s - t0)

    def rate_hz(self, system_id: int, msg_type: str) -> float:
        """Messages per second over the system's observation window (0 if never seen)."""
        n = self.counts.get((system_id, msg_type), 0)
        w = self.window_s(system_id)
        return n / w if w > 0 and n > 0 else 0.0

    def autopilot_heartbeat(self, system_id: int) -> Heartbeat | None:
        """The system's autopilot heartbeat (not a GCS or companion on the same system id)."""
        for (sid, _), hb in sorted(self.heartbeats.items()):
            if (
                sid == system_id
                and hb.autopilot != MAV_AUTOPILOT_INVALID
                and hb.mav_type
                not in (
                    MAV_TYPE_GCS,
                    MAV_TYPE_ONBOARD_CONTROLLER,
                )
            ):
                return hb
        return None

    def systems(self) -> list[int]:
        return sorted({sid for sid, _ in self.counts})


@dataclass(frozen=True, slots=True)
class StateFacts:
    """What the codec made of the link at the end of the window (from mav_link's states)."""

    vehicle_has_kinematics: bool = False
    vehicle_armed: bool = False
    vehicle_mode: str = "UNKNOWN"
    vehicle_landed_state: str = "UNDEFINED"
    carrier_frame_source: str | None = None  # FrameSource name, None if no carrier state
    bad_signature: int = 0
    bad_crc: int = 0
    decoded: int = 0


def _hz(x: float) -> str:
    return f"{x:.1f} Hz"


def _rate_row(
    group: str, name: str, rate: float, source: str, warn_below: float, fail_below: float, fix: str
) -> CheckRow:
    found = f"{_hz(rate)} ({source})" if rate > 0 else "not received"
    expected = f">= {warn_below:.0f} Hz"
    if rate < fail_below:
        st = Status.FAIL
    elif rate < warn_below:
        st = Status.WARN
    else:
        st = Status.OK
    return CheckRow(group, name, st, found, expected, fix)


def _best_rate(mon: LinkMonitor, sysid: int, types: Sequence[str]) -> tuple[float, str]:
    best = (0.0, "-")
    for t in types:
        r = mon.rate_hz(sysid, t)
        if r > best[0]:
            best = (r, t)
    return best


def check_link(
    mon: LinkMonitor, facts: StateFacts, exp: Expectations, window_s: float, live: bool = True
) -> list[CheckRow]:
    """Heartbeats, telemetry rates, carrier frame, clock, signing. ``live=False`` (a recorded
    log): the round trip cannot be measured, so the clock rows are left out."""
    rows: list[CheckRow] = []
    g = "link"
    vid = exp.vehicle_system_id
    hb = mon.autopilot_heartbeat(vid)
    seen = mon.systems()
    if hb is None:
        others = ", ".join(str(s) for s in seen) or "none"
        rows.append(
            CheckRow(
                g,
                f"autopilot HEARTBEAT (system {vid})",
                Status.FAIL,
                f"none in {window_s:.1f} s (systems seen: {others})",
                f"PX4 heartbeat from system {vid}",
                "check the router/serial wiring and --connect; PX4's MAV_SYS_ID must equal the "
                "configured vehicle system id; with signing on, both sides need the same key",
            )
        )
    else:
        ap = "PX4" if hb.autopilot == MAV_AUTOPILOT_PX4 else f"autopilot {hb.autopilot}"
        st = Status.OK if hb.autopilot == MAV_AUTOPILOT_PX4 else Status.FAIL
        rows.append(
            CheckRow(
                g,
                f"autopilot HEARTBEAT (system {vid})",
                st,
                f"{ap}, type {hb.mav_type}, {_hz(mon.rate_hz(vid, 'HEARTBEAT'))}",
                "PX4 (autopilot 12)",
                "" if st is Status.OK else "this service speaks PX4's modes only",
            )
        )
        pos, pos_src = _best_rate(mon, vid, POSITION_MSGS)
        att, att_src = _best_rate(mon, vid, ATTITUDE_MSGS)
        stream_fix = (
            "set MAV_1_MODE = Onboard (PX4 then streams ATTITUDE 100 Hz, LOCAL_POSITION_NED 30 Hz); "
            "check the serial baud (SER_TEL2_BAUD = 921600) and that the router forwards everything"
        )
        rows.append(_rate_row(g, "vehicle position rate", pos, pos_src, 20.0, 5.0, stream_fix))
        rows.append(_rate_row(g, "vehicle attitude rate", att, att_src, 20.0, 5.0, stream_fix))
        ess = mon.rate_hz(vid, "EXTENDED_SYS_STATE")
        rows.append(
            CheckRow(
                g,
                "landed state (EXTENDED_SYS_STATE)",
                Status.OK if ess > 0 else Status.WARN,
                _hz(ess) if ess > 0 else "not received",
                "> 0 Hz (touchdown detection uses it)",
                "" if ess > 0 else "enable the EXTENDED_SYS_STATE stream (MAV_1_MODE = Onboard does)",
            )
        )
        rows.append(
            CheckRow(
                g,
                "vehicle state",
                Status.OK if facts.vehicle_has_kinematics else Status.FAIL,
                f"mode {facts.vehicle_mode}, {'armed' if facts.vehicle_armed else 'disarmed'}, "
                f"{facts.vehicle_landed_state}"
                + ("" if facts.vehicle_has_kinematics else ", no position+attitude"),
                "position, velocity, attitude, rates known",
                ""
                if facts.vehicle_has_kinematics
                else "PX4 has no local position: check EKF2 (GPS or vision)",
            )
        )
    rows += _carrier_rows(mon, facts, exp, window_s)
    for sid in (vid, exp.carrier_system_id):
        seq = mon.seq.get((sid, 1)) if sid is not None else None
        if sid is not None and seq is not None and seq.received >= 50:
            rows.append(_seq_row(sid, seq))
    warnings = [(sid, sev, text) for sid, sev, text in mon.status_texts if sev <= 4]
    for sid, sev, text in warnings[-5:]:
        rows.append(CheckRow(g, f"STATUSTEXT from system {sid}", Status.INFO, text, f"severity {sev}", ""))
    if live:
        rows += _clock_rows(mon)
    else:
        rows.append(
            CheckRow("clock", "round trip", Status.INFO, "not measurable from a recorded log", "-", "")
        )
    rows += _signing_rows(mon, facts, exp)
    return rows


def _seq_row(sysid: int, st: SeqStats) -> CheckRow:
    name = f"packet sequence (system {sysid})"
    found = (
        f"{st.loss_fraction:.1%} lost, {st.duplicates} duplicated, {st.backwards} out of order "
        f"({st.received} packets)"
    )
    expected = "< 2 % lost, no duplicates, in order"
    if st.backwards > 0.01 * st.received:
        return CheckRow(
            "link",
            name,
            Status.FAIL,
            found,
            expected,
            f"two senders use system id {sysid} (two vehicles with one MAV_SYS_ID, or a second "
            "autopilot/simulator on the network): give each its own MAV_SYS_ID",
        )
    if st.duplicates > 0.01 * st.received:
        return CheckRow(
            "link",
            name,
            Status.WARN,
            found,
            expected,
            "packets arrive twice: two routes to the same port (two routers on one serial port, or a "
            "router loop); keep one",
        )
    if st.loss_fraction >= 0.02:
        return CheckRow(
            "link",
            name,
            Status.WARN,
            found,
            expected,
            "a lossy link: check the baud rate, the cable, and the router's load",
        )
    return CheckRow("link", name, Status.OK, found, expected)


def _carrier_rows(mon: LinkMonitor, facts: StateFacts, exp: Expectations, window_s: float) -> list[CheckRow]:
    g = "carrier"
    cid = exp.carrier_system_id
    if cid is None:
        return [CheckRow(g, "carrier", Status.INFO, "not configured", "-", "")]
    rows: list[CheckRow] = []
    hb_n = mon.counts.get((cid, "HEARTBEAT"), 0)
    rows.append(
        CheckRow(
            g,
            f"carrier HEARTBEAT (system {cid})",
            Status.OK if hb_n > 0 else Status.FAIL,
            _hz(mon.rate_hz(cid, "HEARTBEAT")) if hb_n else f"none in {window_s:.1f} s",
            f"heartbeat from system {cid}",
            ""
            if hb_n
            else "is the carrier's telemetry routed to this link (or on a link of its own: "
            "--carrier-connect URL)? is --carrier-sysid right?",
        )
    )
    if hb_n == 0:
        return rows
    pos, src = _best_rate(mon, cid, CARRIER_POSITION_MSGS)
    rows.append(
        _rate_row(
            g,
            "carrier position rate",
            pos,
            src,
            20.0,
            4.0,
            "raise the carrier's LOCAL_POSITION_NED/GLOBAL_POSITION_INT rate (the service aborts "
            f"on carrier data older than {exp.carrier_timeout_s} s)",
        )
    )
    fs = facts.carrier_frame_source
    rows.append(
        CheckRow(
            g,
            "carrier in vehicle frame",
            Status.OK if fs is not None else Status.FAIL,
            fs or "no carrier state",
            "carrier position resolvable in the vehicle's local frame",
            ""
            if fs
            else "the vehicle must send GPS_GLOBAL_ORIGIN or HOME_POSITION (a GPS fix or a set "
            "EKF origin), or both must share one local origin",
        )
    )
    return rows


def _clock_rows(mon: LinkMonitor) -> list[CheckRow]:
    g = "clock"
    rows: list[CheckRow] = []
    if mon.timesync:
        rtts = [s.rtt_s for s in mon.timesync]
        med = statistics.median(rtts)
        off = statistics.median(s.offset_s for s in mon.timesync)
        if med > 0.2:
            st = Status.FAIL
        elif med > 0.04:
            st = Status.WARN
        else:
            st = Status.OK
        rows.append(
            CheckRow(
                g,
                "round trip (TIMESYNC)",
                st,
                f"{med * 1e3:.1f} ms median, {max(rtts) * 1e3:.1f} ms max ({len(rtts)} samples)",
                "<= 40 ms (2 control periods); > 200 ms blocks",
                ""
                if st is Status.OK
                else "a slow router or radio between PX4 and the service: use "
                "the serial/USB link on the companion itself, 921600 baud",
            )
        )
        rows.append(
            CheckRow(g, "clock offset (TIMESYNC)", Status.INFO, f"PX4 - companion = {off:+.3f} s", "-", "")
        )
    elif mon.system_time is None:
        rows.append(
            CheckRow(
                g,
                "round trip (TIMESYNC)",
                Status.WARN,
                "no TIMESYNC answer, no SYSTEM_TIME",
                "TIMESYNC answered",
                "latency cannot be measured; PX4 answers TIMESYNC on its MAVLink instances",
            )
        )
    if mon.system_time is not None:
        remote, local = mon.system_time
        if remote <= 0:
            rows.append(
                CheckRow(g, "PX4 wall clock (SYSTEM_TIME)", Status.INFO, "not set (no GPS time)", "-", "")
            )
        else:
            d = remote - local
            st = Status.OK if abs(d) <= 60.0 else Status.WARN
            rows.append(
                CheckRow(
                    g,
                    "PX4 wall clock (SYSTEM_TIME)",
                    st,
                    f"PX4 - companion = {d:+.1f} s",
                    "within 60 s (signing timestamps, log times)",
                    "" if st is Status.OK else "run NTP/chrony on the companion (or give PX4 GPS time)",
                )
            )
    return rows


def _signing_rows(mon: LinkMonitor, facts: StateFacts, exp: Expectations) -> list[CheckRow]:
    g = "signing"
    vid = exp.vehicle_system_id
    signed = mon.signed_frames.get(vid, 0)
    unsigned = mon.unsigned_frames.get(vid, 0)
    if exp.signing:
        if signed > 0 and facts.bad_signature == 0:
            return [
                CheckRow(
                    g, "MAVLink 2 signing", Status.OK, f"on, {signed} frames verified", "on (key configured)"
                )
            ]
        if signed > 0:
            return [
                CheckRow(
                    g,
                    "MAVLink 2 signing",
                    Status.WARN,
                    f"on, {signed} verified, {facts.bad_signature} rejected",
                    "on, none rejected",
                    "another sender on the link signs with a different key or not at all",
                )
            ]
        return [
            CheckRow(
                g,
                "MAVLink 2 signing",
                Status.FAIL,
                f"no frame verified ({facts.bad_signature} rejected as bad signature)",
                "PX4 signs with the configured key",
                "signing mismatch: give PX4 the same key (MAV_CMD_SETUP_SIGNING from the ground "
                "station) or remove signing_key from the config",
            )
        ]
    if signed > 0:
        return [
            CheckRow(
                g,
                "MAVLink 2 signing",
                Status.FAIL,
                f"PX4 signs ({signed} signed frames) but no key is configured",
                "both sides signed, or neither",
                "PX4 will drop the service's unsigned setpoints: set signing_key in the config to PX4's key",
            )
        ]
    return [
        CheckRow(
            g,
            "MAVLink 2 signing",
            Status.INFO,
            f"off ({unsigned} unsigned frames)",
            "off (no key configured)",
            "",
        )
    ]


# --------------------------------------------------------------------------- PX4 parameters

# MAV_PARAM_TYPE codes carried bytewise (PX4) in PARAM_VALUE.param_value
_INT_FORMATS = {1: "<B", 2: "<b", 3: "<H", 4: "<h", 5: "<I", 6: "<i"}
MAV_PARAM_TYPE_REAL32 = 9


def decode_param_value(wire_value: float, param_type: int) -> float:
    """PX4 sends integer parameters bytewise in the float field (PARAM_ENCODE_BYTEWISE); real32
    values are sent as they are."""
    fmt = _INT_FORMATS.get(int(param_type))
    if fmt is None:
        return float(wire_value)
    raw = struct.pack("<f", float(wire_value))
    size = struct.calcsize(fmt)
    return float(struct.unpack(fmt, raw[:size])[0])


# PX4 parameters read by the check; required ones FAIL when missing.
ATTITUDE_GAIN_TOLERANCE = 0.1  # MC_ROLL_P / MC_PITCH_P within this fraction of vehicle.attitude_p_gain
HOLD_LATENCY_MARGIN_S = 0.2  # COM_OF_LOSS_T at most limits.hold_s less this (link latency, PX4 loop)
REQUIRED_PARAMS = ("COM_OF_LOSS_T", "COM_OBL_RC_ACT", "MPC_THR_HOVER", "MAV_SYS_ID")
OPTIONAL_PARAMS = (
    "MAV_0_CONFIG",
    "MAV_0_MODE",
    "MAV_1_CONFIG",
    "MAV_1_MODE",
    "MAV_2_CONFIG",
    "MAV_2_MODE",
    "MAV_0_FORWARD",
    "MAV_1_FORWARD",
    "MAV_2_FORWARD",
    "MAV_FWDEXTSP",
    "MC_ROLLRATE_MAX",
    "MC_PITCHRATE_MAX",
    "MC_YAWRATE_MAX",
    "MC_ROLL_P",
    "MC_PITCH_P",
    "COM_RCL_EXCEPT",
    "COM_DISARM_LAND",
    "SYS_HITL",
)
ALL_PARAMS = REQUIRED_PARAMS + OPTIONAL_PARAMS

OBL_ACTIONS = {
    0: "Position mode",
    1: "Altitude mode",
    2: "Manual/Stabilized",
    3: "Return",
    4: "Land",
    5: "Hold",
    6: "Terminate",
    7: "Disarm",
}
MAV_MODES = {
    0: "Normal",
    1: "Custom",
    2: "Onboard",
    3: "OSD",
    4: "Magic",
    5: "Config",
    6: "Iridium",
    7: "Minimal",
    8: "External Vision",
    10: "Gimbal",
    11: "Onboard Low Bandwidth",
    12: "uAvionix",
}
MAV_CONFIGS = {0: "Disabled", 101: "TELEM1", 102: "TELEM2", 103: "TELEM3", 104: "TELEM/SERIAL4"}
MAV_MODE_ONBOARD = 2


def _missing(name: str, required: bool) -> CheckRow:
    return CheckRow(
        "px4",
        name,
        Status.FAIL if required else Status.INFO,
        "no answer to PARAM_REQUEST_READ",
        "readable" if required else "-",
        "is the link to PX4 up, and is this PX4 (v1.13 or newer)?" if required else "",
    )


def check_params(params: Mapping[str, float], exp: Expectations) -> list[CheckRow]:
    """PX4 parameters offboard attitude control depends on (``params``: name -> decoded value;
    a name absent from it was not answered)."""
    g = "px4"
    rows: list[CheckRow] = []

    v = params.get("MAV_SYS_ID")
    if v is None:
        rows.append(_missing("MAV_SYS_ID", True))
    else:
        ok = int(v) == exp.vehicle_system_id
        rows.append(
            CheckRow(
                g,
                "MAV_SYS_ID",
                Status.OK if ok else Status.FAIL,
                f"{int(v)}",
                f"{exp.vehicle_system_id} (config vehicle system id)",
                "" if ok else "set the config's vehicle system id to PX4's MAV_SYS_ID",
            )
        )

    v = params.get("COM_OF_LOSS_T")
    if v is None:
        rows.append(_missing("COM_OF_LOSS_T", True))
    else:
        # the service makes every setpoint safe to be held limits.hold_s (HoldEnvelope): PX4 must
        # not hold one longer than that, less the link's latency
        hi = min(1.0, exp.hold_s - HOLD_LATENCY_MARGIN_S) if exp.hold_s > 0.0 else 1.0
        if 0.2 <= v <= hi:
            st = Status.OK
        elif hi < v <= 2.0:
            st = Status.WARN
        else:
            st = Status.FAIL
        held = (
            f"; the service's setpoints are safe to hold {exp.hold_s:g} s (limits.hold_s)"
            if exp.hold_s > 0.0
            else "; limits.hold_s = 0: the service does not make its setpoints safe to hold"
        )
        rows.append(
            CheckRow(
                g,
                "COM_OF_LOSS_T (offboard loss timeout)",
                st,
                f"{v:.2f} s",
                f"0.2 .. {hi:.2f} s",
                ""
                if st is Status.OK
                else f"param set COM_OF_LOSS_T {max(0.2, hi):.1f} (longer: PX4 keeps flying the "
                "last attitude setpoint after the service stops; shorter than 0.2 s: one late packet "
                f"triggers the failsafe){held}",
            )
        )

    v = params.get("COM_OBL_RC_ACT")
    if v is None:
        rows.append(_missing("COM_OBL_RC_ACT", True))
    else:
        act = int(v)
        name = OBL_ACTIONS.get(act, f"unknown ({act})")
        if act in (0, 5):
            st = Status.OK
        elif act in (1, 2, 3):
            st = Status.WARN
        else:
            st = Status.FAIL
        rows.append(
            CheckRow(
                g,
                "COM_OBL_RC_ACT (action on offboard loss)",
                st,
                f"{act} = {name}",
                "0 Position or 5 Hold",
                ""
                if st is Status.OK
                else "param set COM_OBL_RC_ACT 5 (Hold): Land descends blindly onto "
                "whatever is below (the moving carrier), Return climbs and flies away, "
                "Terminate/Disarm drop the vehicle",
            )
        )

    rows += _onboard_link_rows(params)
    rows += forwarding_rows(params)

    v = params.get("MAV_FWDEXTSP")
    if v is not None:
        ok = int(v) == 1
        rows.append(
            CheckRow(
                g,
                "MAV_FWDEXTSP (external setpoints)",
                Status.OK if ok else Status.FAIL,
                f"{int(v)}",
                "1",
                "" if ok else "param set MAV_FWDEXTSP 1 (else SET_ATTITUDE_TARGET is not forwarded)",
            )
        )

    v = params.get("MPC_THR_HOVER")
    if v is None:
        rows.append(_missing("MPC_THR_HOVER", True))
    else:
        d = exp.hover_thrust_normalized - v
        if abs(d) <= 0.05:
            st = Status.OK
        elif abs(d) <= 0.10:
            st = Status.WARN
        else:
            st = Status.FAIL
        acc = exp.vehicle.gravity_mps2 * abs(d) / max(v, 1e-3)
        rows.append(
            CheckRow(
                g,
                "MPC_THR_HOVER vs configured hover thrust",
                st,
                f"{v:.3f} (config {exp.hover_thrust_normalized:.3f})",
                "within 0.05",
                ""
                if st is Status.OK
                else f"the service would start with ~{acc:.1f} m/s^2 of vertical "
                f"error: set hover_thrust_normalized = {v:.2f} in the config (after a hover test, use "
                "the value PX4's hover thrust estimator settled on)",
            )
        )

    rate_limit_degps = math.degrees(exp.vehicle.body_rate_max_radps)
    for pname, axis, required_ok in (
        ("MC_ROLLRATE_MAX", "roll", True),
        ("MC_PITCHRATE_MAX", "pitch", True),
        ("MC_YAWRATE_MAX", "yaw", False),
    ):
        v = params.get(pname)
        if v is None:
            continue
        ok = v >= rate_limit_degps
        st = Status.OK if ok else (Status.FAIL if required_ok else Status.WARN)
        rows.append(
            CheckRow(
                g,
                f"{pname} ({axis} rate limit)",
                st,
                f"{v:.0f} deg/s",
                f">= {rate_limit_degps:.0f} deg/s (planner body_rate_max)",
                ""
                if ok
                else f"raise {pname} or lower the vehicle's body_rate_max_radps: PX4 cannot follow "
                "the planned rotations",
            )
        )

    # the attitude setpoint leads the NMPC's attitude by 1 / vehicle.attitude_p_gain, which is right
    # only for PX4's own gain (px4-sih, paper-4: 9-10 cm tracking RMSE at the lead of 6.5 on 4.0)
    for pname in ("MC_ROLL_P", "MC_PITCH_P"):
        v = params.get(pname)
        if v is None:
            continue
        ok = abs(v - exp.attitude_p_gain) <= ATTITUDE_GAIN_TOLERANCE * exp.attitude_p_gain
        rows.append(
            CheckRow(
                g,
                f"{pname} vs vehicle.attitude_p_gain",
                Status.OK if ok else Status.WARN,
                f"{v:.2f} (config {exp.attitude_p_gain:.2f})",
                f"within {ATTITUDE_GAIN_TOLERANCE:.0%}",
                ""
                if ok
                else f"set vehicle.attitude_p_gain = {v:.2f} in the config: the attitude setpoint "
                "leads by 1 / that gain, and with another the vehicle lags or overshoots its reference",
            )
        )

    v = params.get("COM_RCL_EXCEPT")
    if v is not None:
        bit = (int(v) >> 2) & 1
        rows.append(
            CheckRow(
                g,
                "COM_RCL_EXCEPT (RC loss in offboard)",
                Status.INFO,
                f"{int(v)} ({'RC loss ignored' if bit else 'RC loss failsafe'} in OFFBOARD)",
                "either (flying without RC needs bit 2)",
                "",
            )
        )
    v = params.get("COM_DISARM_LAND")
    if v is not None:
        rows.append(
            CheckRow(
                g,
                "COM_DISARM_LAND (auto disarm)",
                Status.INFO,
                f"{v:.1f} s",
                "the service disarms on touchdown itself; PX4 may disarm earlier",
                "",
            )
        )
    return rows


def px4_sitl(params: Mapping[str, float]) -> bool:
    """PX4 SITL: it answers SYS_HITL (so parameters are readable) but has no MAV_x_CONFIG, a
    serial port's parameter (measured on SIH, PX4 main 02e73e3b: MAV_x_MODE and MAV_x_FORWARD
    exist and are unused; its UDP links come from the start-up script, forwarding on)."""
    return "SYS_HITL" in params and not any(f"MAV_{i}_CONFIG" in params for i in range(3))


SITL_LINKS = "PX4 SITL: no serial ports; its UDP links come from the start-up script (forwarding on)"


def _onboard_link_rows(params: Mapping[str, float]) -> list[CheckRow]:
    g = "px4"
    if px4_sitl(params):
        return [
            CheckRow(
                g,
                "onboard link (MAV_x_MODE/CONFIG)",
                Status.INFO,
                SITL_LINKS,
                "an instance with MODE Onboard",
                "",
            )
        ]
    instances = []
    for i in range(3):
        mode = params.get(f"MAV_{i}_MODE")
        cfg = params.get(f"MAV_{i}_CONFIG")
        if mode is not None and cfg is not None:
            instances.append((i, int(mode), int(cfg)))
    if not instances:
        return [
            CheckRow(
                g,
                "onboard link (MAV_x_MODE/CONFIG)",
                Status.WARN,
                "MAV_0..2_MODE/CONFIG not readable",
                "an instance with MODE Onboard",
                "set MAV_1_CONFIG = TELEM2, MAV_1_MODE = Onboard",
            )
        ]
    onboard = [x for x in instances if x[1] == MAV_MODE_ONBOARD and x[2] != 0]
    desc = (
        ", ".join(
            f"MAV_{i}: {MAV_CONFIGS.get(c, str(c))}/{MAV_MODES.get(m, str(m))}"
            for i, m, c in instances
            if c != 0
        )
        or "all disabled"
    )
    if onboard:
        return [
            CheckRow(g, "onboard link (MAV_x_MODE/CONFIG)", Status.OK, desc, "an instance with MODE Onboard")
        ]
    return [
        CheckRow(
            g,
            "onboard link (MAV_x_MODE/CONFIG)",
            Status.WARN,
            desc,
            "an instance with MODE Onboard",
            "param set MAV_1_CONFIG 102 (TELEM2), MAV_1_MODE 2 (Onboard), SER_TEL2_BAUD 921600, reboot "
            "(over USB the rates decide: see the rate rows)",
        )
    ]


FORWARD_ROW = "companion messages to the GCS (MAV_x_FORWARD)"


def forwarding_rows(params: Mapping[str, float]) -> list[CheckRow]:
    """Does PX4 pass the service's STATUSTEXT / NAMED_VALUE_FLOAT on to the ground station? PX4
    forwards a message received on an instance with MAV_x_FORWARD = 1 to every other instance with
    MAV_x_FORWARD = 1 (Mavlink::forward_message); the defaults are MAV_0 on, MAV_1 and MAV_2 off,
    so a companion on TELEM2 (MAV_1) is not heard by the ground station until it is switched on.
    The companion's instance is the one in Onboard mode. Not blocking (WARN): the pilot just sees
    nothing of what the service does."""
    g = "px4"
    inst = []
    for i in range(3):
        mode, cfg, fwd = (params.get(f"MAV_{i}_{k}") for k in ("MODE", "CONFIG", "FORWARD"))
        if mode is not None and cfg is not None and int(cfg) != 0:
            inst.append((i, int(mode), int(cfg), None if fwd is None else int(fwd)))
    onboard = [x for x in inst if x[1] == MAV_MODE_ONBOARD]
    expected = "1 on the companion's link and on the GCS link"
    if px4_sitl(params):
        return [CheckRow(g, FORWARD_ROW, Status.INFO, SITL_LINKS, expected, "")]
    if not any(params.get(f"MAV_{i}_MODE") is not None for i in range(3)):
        # PX4 SITL: its UDP links come from the start-up script (all with -f: forwarding on)
        return [
            CheckRow(
                g,
                FORWARD_ROW,
                Status.INFO,
                "MAV_0..2_* not readable (PX4 SITL starts its links with forwarding on)",
                expected,
                "",
            )
        ]
    if not onboard:
        return [
            CheckRow(
                g,
                FORWARD_ROW,
                Status.WARN,
                "companion link not identified (no MAV_x in Onboard mode)",
                expected,
                "on the companion's MAVLink instance x: param set MAV_x_FORWARD 1, reboot PX4 (else "
                "the ground station never shows the service's messages)",
            )
        ]
    i, _m, c, fwd = onboard[0]
    link = f"MAV_{i} ({MAV_CONFIGS.get(c, str(c))})"
    if fwd is None:
        return [CheckRow(g, FORWARD_ROW, Status.INFO, f"MAV_{i}_FORWARD not readable", expected, "")]
    others = [x for x in inst if x[0] != i and x[3] is not None]
    gcs_fwd = [x for x in others if x[3] == 1]
    found = f"{link}: {fwd}" + "".join(
        f", MAV_{j} ({MAV_CONFIGS.get(cj, str(cj))}): {fj}" for j, _, cj, fj in others
    )
    if fwd != 1:
        return [
            CheckRow(
                g,
                FORWARD_ROW,
                Status.WARN,
                found,
                expected,
                f"param set MAV_{i}_FORWARD 1, reboot PX4: PX4 then passes the service's STATUSTEXT to "
                "the ground station (QGroundControl shows engaged, failsafes and why, landed); not "
                "needed for a GCS behind mavlink-router on the companion",
            )
        ]
    if others and not gcs_fwd:
        j = others[0][0]
        return [
            CheckRow(
                g,
                FORWARD_ROW,
                Status.WARN,
                found,
                expected,
                f"param set MAV_{j}_FORWARD 1 on the ground station's link (e.g. the radio), reboot PX4 "
                "(PX4 forwards only between links that both have it on; its USB link never forwards)",
            )
        ]
    return [CheckRow(g, FORWARD_ROW, Status.OK, found, expected, "")]


# --------------------------------------------------------------------------- config sanity


def check_config(exp: Expectations) -> list[CheckRow]:
    """Vehicle parameters and limits in the config: physically consistent, flyable margins."""
    g = "config"
    rows: list[CheckRow] = []
    p = exp.vehicle
    weight = p.mass_kg * p.gravity_mps2
    tw = 4.0 * p.rotor_thrust_max_n / weight
    if tw < 1.2:
        st = Status.FAIL
    elif tw < 1.6:
        st = Status.WARN
    else:
        st = Status.OK
    rows.append(
        CheckRow(
            g,
            "thrust-to-weight (vehicle)",
            st,
            f"{tw:.2f} ({4 * p.rotor_thrust_max_n:.1f} N / {weight:.1f} N)",
            ">= 1.6 (1.2 blocks)",
            "" if st is Status.OK else "check mass_kg and rotor_thrust_max_n in the config (per rotor, N)",
        )
    )
    hov = p.hover_rotor_thrust_n
    ok = p.rotor_thrust_min_n < hov < p.rotor_thrust_max_n
    rows.append(
        CheckRow(
            g,
            "hover inside rotor thrust range",
            Status.OK if ok else Status.FAIL,
            f"{hov:.2f} N per rotor in [{p.rotor_thrust_min_n:.2f}, {p.rotor_thrust_max_n:.2f}]",
            "min < hover < max",
            "" if ok else "rotor_thrust_min_n/max_n are per rotor; the vehicle cannot hover inside them",
        )
    )
    h = exp.hover_thrust_normalized
    if not (0.1 <= h <= 0.8):
        st = Status.FAIL
    elif h > 0.7:
        st = Status.WARN
    else:
        st = Status.OK
    rows.append(
        CheckRow(
            g,
            "hover thrust (normalized)",
            st,
            f"{h:.3f}",
            "0.1 .. 0.7 (0.8 blocks)",
            ""
            if st is Status.OK
            else "hover above 0.7 leaves little authority to brake a descent: "
            "lighter payload or stronger motors",
        )
    )
    if 0.02 <= h <= 0.98 and 0.0 <= exp.motor_curve_k <= 1.0:
        full_n = ThrustMap(h, weight, exp.motor_curve_k).full_thrust_n
        plan_max_n = 4.0 * p.rotor_thrust_max_n
        ratio = full_n / plan_max_n
        # WARN only: whether a plan really needs more is checked on the first plan (planner rows)
        st = Status.OK if ratio >= 0.95 else Status.WARN
        rows.append(
            CheckRow(
                g,
                "full thrust (thrust map) vs planner max",
                st,
                f"{full_n:.1f} N at thrust 1.0 vs {plan_max_n:.1f} N planned max",
                ">= 95% of the planner's 4 x rotor_thrust_max_n",
                ""
                if st is Status.OK
                else "the hover thrust implies less full thrust than the planner "
                "may ask for (setpoints above it saturate at 1.0): lower rotor_thrust_max_n in the "
                "scenario to what the motors give, or check hover_thrust",
            )
        )
    ok = 5.0 <= exp.max_tilt_deg <= 60.0
    rows.append(
        CheckRow(
            g,
            "tilt limit",
            Status.OK if ok else Status.FAIL,
            f"{exp.max_tilt_deg:.0f} deg",
            "5 .. 60 deg",
            "" if ok else "fix the tilt limit in the config",
        )
    )
    ok = exp.carrier_system_id is None or exp.carrier_system_id != exp.vehicle_system_id
    rows.append(
        CheckRow(
            g,
            "system ids",
            Status.OK if ok else Status.FAIL,
            f"vehicle {exp.vehicle_system_id}, carrier {exp.carrier_system_id}",
            "distinct",
            "" if ok else "the carrier needs its own MAVLink system id",
        )
    )
    ok = exp.setpoint_rate_hz >= 20.0
    rows.append(
        CheckRow(
            g,
            "setpoint rate",
            Status.OK if ok else Status.FAIL,
            f"{exp.setpoint_rate_hz:.0f} Hz",
            ">= 20 Hz (PX4 needs > 2 Hz; the NMPC runs at 50 Hz)",
            "" if ok else "raise the control rate in the config",
        )
    )
    return rows


# --------------------------------------------------------------------------- planner timing


@dataclass(frozen=True, slots=True)
class PlannerTiming:
    """Planner timings on this machine (ms): build (compile the problems), warm-up (first solve),
    first plan (LC + SCP from the scenario start), replans (warm-started re-solves along the first
    plan, as the service runs them)."""

    scenario: str
    build_ms: float
    warm_up_ms: float
    first_plan_ms: float
    replan_ms: tuple[float, ...]
    max_collective_thrust_n: float  # largest collective thrust the first plan asks for (N)
    status: str


def check_planner(t: PlannerTiming | None, exp: Expectations, error: str | None = None) -> list[CheckRow]:
    g = "planner"
    if t is None:
        return [
            CheckRow(
                g,
                "planner",
                Status.FAIL,
                error or "not run",
                "builds and solves the configured scenario",
                "see the error; `avc-lander plan SCENARIO` shows the same failure",
            )
        ]
    start_ms = t.build_ms + t.warm_up_ms
    ok = start_ms <= exp.planner_start_s * 1e3
    rows = [
        CheckRow(
            g,
            f"build + warm-up ({t.scenario})",
            Status.OK if ok else Status.FAIL,
            f"{t.build_ms:.0f} + {t.warm_up_ms:.0f} ms",
            f"<= {exp.planner_start_s:.0f} s (timeouts.planner_start_s)",
            ""
            if ok
            else "the service would give up starting its planner: a faster companion, or raise "
            "timeouts.planner_start_s",
        )
    ]
    ok = t.first_plan_ms <= exp.first_plan_s * 1e3
    rows.append(
        CheckRow(
            g,
            "first plan (LC + SCP from the start)",
            Status.OK if ok else Status.FAIL,
            f"{t.first_plan_ms:.0f} ms ({t.status})",
            f"<= {exp.first_plan_s:.1f} s (timeouts.first_plan_s)",
            ""
            if ok
            else "the service would abort right after engagement (no first plan in time): "
            "fewer nodes in the scenario, a faster companion, or raise timeouts.first_plan_s",
        )
    )
    h = exp.hover_thrust_normalized
    if 0.02 <= h <= 0.98 and 0.0 <= exp.motor_curve_k <= 1.0 and math.isfinite(t.max_collective_thrust_n):
        p = exp.vehicle
        full_n = ThrustMap(h, p.mass_kg * p.gravity_mps2, exp.motor_curve_k).full_thrust_n
        ok = t.max_collective_thrust_n <= full_n
        rows.append(
            CheckRow(
                g,
                "first plan thrust vs full thrust",
                # WARN: the NMPC saturates at 1.0 and the replanner absorbs short saturation; the
                # limits, not the vehicle, are inconsistent
                Status.OK if ok else Status.WARN,
                f"{t.max_collective_thrust_n:.1f} N planned, {full_n:.1f} N at thrust 1.0",
                "planned <= full thrust (from the hover thrust)",
                ""
                if ok
                else "the plan asks for more thrust than PX4 gives at 1.0 with this hover thrust "
                "(setpoints saturate): set the scenario's rotor_thrust_max_n to what the motors give "
                "(full thrust / 4), or check hover_thrust",
            )
        )
    period_ms = exp.replan_period_s * 1e3
    if not t.replan_ms:
        rows.append(CheckRow(g, "replan time", Status.FAIL, f"no plan ({t.status})", "a usable plan", ""))
        return rows
    med = statistics.median(t.replan_ms)
    # slower replans are not a block by themselves: the tracker keeps the last good plan and the
    # service judges lateness against the compute time it expects (timeouts.replan_deadline_s)
    st = Status.WARN if med > period_ms else Status.OK
    rows.append(
        CheckRow(
            g,
            "replan time (median)",
            st,
            f"{med:.0f} ms (max {max(t.replan_ms):.0f}, {len(t.replan_ms)} replans)",
            f"<= {period_ms:.0f} ms (1 / rates.replan_hz)",
            ""
            if st is Status.OK
            else "this computer is too slow for the configured replan rate: "
            "lower rates.replan_hz, fewer nodes in the scenario, a faster companion, or nothing else "
            "running on it",
        )
    )
    return rows


# --------------------------------------------------------------------------- host
# the unit's scheduling keys the service wants (deploy/systemd/avc-lander.service): the control
# loop above ordinary work, the planner worker 5 below it (it calls nice(5) itself), never a
# real-time policy (a busy loop there would starve PX4's link)
UNIT_NICE_MAX = 0


def check_host(load_1min: float, cores: int, unit_text: str | None, unit_path: str) -> list[CheckRow]:
    """The companion computer: its CPU load now (``os.getloadavg()[0]`` over ``cores``) and the
    installed service unit's priorities (``unit_text`` None: no unit installed at ``unit_path``).

    Why: a landing's compute competes with everything else on the board; with a busy process
    beside it the demo still landed (bench/bench_cpu_budget.py), but a load above the core count
    means the control loop waits for a core, and every wait is latency the NMPC must predict over."""
    g = "host"
    rows: list[CheckRow] = []
    per_core = load_1min / max(cores, 1)
    st = Status.OK if per_core <= 1.0 else Status.WARN
    rows.append(
        CheckRow(
            g,
            "CPU load",
            st,
            f"{load_1min:.2f} over the last minute on {cores} cores ({per_core:.2f} per core)",
            "<= 1 per core",
            "" if st is Status.OK else "stop what else runs on the companion computer before a landing",
        )
    )
    if unit_text is None:
        rows.append(CheckRow(g, "service unit priority", Status.INFO, f"no unit at {unit_path}", "-", ""))
        return rows
    keys: dict[str, str] = {}
    for line in unit_text.splitlines():
        s = line.strip()
        if s and not s.startswith(("#", ";", "[")) and "=" in s:
            k, v = s.split("=", 1)
            keys[k.strip()] = v.strip()
    try:
        nice = int(keys.get("Nice", "0"))
    except ValueError:
        nice = None
    policy = keys.get("CPUSchedulingPolicy", "other").lower()
    found = f"Nice={keys.get('Nice', '0 (unset)')}, CPUSchedulingPolicy={policy}"
    if "CPUAffinity" in keys:
        found += f", CPUAffinity={keys['CPUAffinity']}"
    if nice is None or policy in ("fifo", "rr"):
        st = Status.FAIL
        fix = "Nice must be an integer; no real-time policy (fifo/rr): a busy loop there starves the link"
    elif nice > UNIT_NICE_MAX:
        st, fix = Status.WARN, "set Nice=-5 (deploy/systemd/avc-lander.service): the control loop first"
    else:
        st, fix = Status.OK, ""
    rows.append(
        CheckRow(g, "service unit priority", st, found, f"Nice <= {UNIT_NICE_MAX}, policy other/batch", fix)
    )
    return rows
