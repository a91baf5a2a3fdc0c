"""The guidance core against the mock's sans-I/O world in virtual time: no sockets, no processes.

:class:`VirtualFlight` couples a :class:`companion.guidance.GuidanceCore` to a
:class:`mav_link.mock.px4_behaviour.MockWorld` through real MAVLink bytes in memory (the mock's
telemetry is packed by the codec's :class:`~mav_link.codec.Encoder` and decoded by the service's
:class:`~mav_link.codec.Decoder`; the core's setpoints and commands are packed and handed to the
world), on one virtual clock (s, the world's sim time). The core is driven exactly as the service
drives it: it ticks on fresh attitude/odometry telemetry (at least at ``rates.control_hz``), PX4
commands wait for their COMMAND_ACK (retried once), and the planner (the service's, in process)
answers after its compute time: the measured wall time times ``compute_factor`` (a slower
companion computer), or a fixed modelled time (``compute_s``: reproducible runs, tests).

Faults (:class:`Faults`) are what ``sitl_tests/faultproxy.py`` does on UDP: telemetry cuts timed
from the first OFFBOARD heartbeat, a carrier swerve from the lander's arrival above the carrier,
a ground station's switch to Hold, planner failures (``faults.planner_fail_after`` in the config).

Frames: ENU z-up (the core's), NED only inside the MAVLink messages.
"""

from __future__ import annotations

import dataclasses
import heapq
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from pymavlink.dialects.v20 import common as mavlink2

from companion.config import ServiceConfig
from companion.guidance import (
    CONTROL_MIN_GAP,
    CONTROL_PERIOD_MARGIN,
    QUIET_KINDS,
    GuidanceCore,
    Px4Command,
    TickOutput,
)
from companion.mission import State
from companion.pilot import PilotMessenger, PilotText
from companion.replanner import PlanReply, PlanRequest, answer, make_planner
from companion.status import report_dict
from mav_link import px4_modes
from mav_link.codec import Decoder, DecoderConfig, Encoder
from mav_link.mock.px4_behaviour import MockWorld, OutMsg
from mav_link.states import CarrierState, CommandAck, SetpointEcho, StatusText, VehicleState
from planning.model import FloatArray

# the service's timing, modelled (see companion.service)
TICK_DELAY_S = 0.005  # telemetry received -> setpoint at the vehicle (the service: p50 9 ms loaded)
COMMAND_DELAY_S = 0.002  # a command's trip to the vehicle
PILOT_PERIOD_S = 0.1  # the service's pilot loop: values in, rate-limited messages out
NEAR_HEIGHT_M = 0.9  # swerve trigger: lander this far above the carrier at most ...
NEAR_RADIUS_M = 1.0  # ... and this close beside it (as the fault proxy)
GCS_SYSID, GCS_COMPID = 255, 190
PX4_OFFBOARD_MAIN = int(px4_modes.Px4MainMode.OFFBOARD)
HOLD_MAIN, HOLD_SUB = (float(v) for v in px4_modes.HOLD_MODE)
MAV_CMD_DO_SET_MODE = px4_modes.MAV_CMD_DO_SET_MODE
MAV_RESULT_IN_PROGRESS = px4_modes.MAV_RESULT_IN_PROGRESS
_CUSTOM = float(px4_modes.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED)
# COMMAND_LONG (command, params) of each PX4 command, as mav_link.px4_commands sends them
_COMMAND_LONG: dict[Px4Command, tuple[int, tuple[float, ...]]] = {
    Px4Command.ARM: (px4_modes.MAV_CMD_COMPONENT_ARM_DISARM, (1.0, 0.0)),
    Px4Command.DISARM: (px4_modes.MAV_CMD_COMPONENT_ARM_DISARM, (0.0, 0.0)),
    Px4Command.FORCE_DISARM: (px4_modes.MAV_CMD_COMPONENT_ARM_DISARM, (0.0, px4_modes.ARM_FORCE_MAGIC)),
    Px4Command.OFFBOARD: (MAV_CMD_DO_SET_MODE, (_CUSTOM, *(float(v) for v in px4_modes.OFFBOARD_MODE))),
    Px4Command.HOLD: (MAV_CMD_DO_SET_MODE, (_CUSTOM, HOLD_MAIN, HOLD_SUB)),
}


@dataclass(frozen=True)
class Faults:
    """Injected faults (times in s of virtual time). ``cut_*``: (delay after the first OFFBOARD
    heartbeat, duration) during which that system's telemetry is dropped; ``swerve``: (amplitude m,
    duration s) of a smooth eastward excursion of the carrier's reported position from the moment
    the lander is near above it; ``pilot_switch_s``: a ground station sends DO_SET_MODE Hold this
    long after OFFBOARD; ``kill_s``: the companion dies this long after OFFBOARD (SIGKILL: nothing
    more leaves it, PX4 holds the last setpoint and then flies its own failsafe; the flight ends
    when the mock's vehicle is disarmed or ``max_time_s`` runs out); ``intruder_hz``: unsigned
    packets claiming to be the vehicle (a heartbeat in POSCTL, then a position 70 m away, in turn)
    reach the companion at this rate from the first OFFBOARD heartbeat on (a signed link must
    reject them: ``VirtualFlight(signing_key=...)``); ``stale_heartbeat_s``: this long after PX4's
    acknowledgement of OFFBOARD, a heartbeat in the mode before it reaches the companion (one PX4
    built before it switched: genuine PX4 SITL sent one 17 ms after the ACK)."""

    cut_vehicle: tuple[float, float] | None = None
    cut_carrier: tuple[float, float] | None = None
    swerve: tuple[float, float] | None = None
    pilot_switch_s: float | None = None
    kill_s: float | None = None
    intruder_hz: float = 0.0
    stale_heartbeat_s: float | None = None


@dataclass
class FaultLog:
    """What the faults did (as the fault proxy's log)."""

    trigger_offboard_s: float | None = None
    trigger_near_s: float | None = None
    dropped_vehicle: int = 0
    dropped_carrier: int = 0
    swerved: int = 0
    pilot_switch_s: float | None = None
    last_setpoint_s: float | None = None
    killed_s: float | None = None
    intruder: int = 0
    stale_heartbeat_s: float | None = None


@dataclass(frozen=True)
class GcsMessage:
    """What the companion sent for the pilot (component 191) and PX4 forwards to the ground
    station, as parsed from its bytes: STATUSTEXT (``severity``, ``text``) or NAMED_VALUE_FLOAT
    (``name``, ``value``; severity None)."""

    t_s: float
    severity: int | None
    text: str
    value: float | None = None


@dataclass(frozen=True)
class SentSetpoint:
    """A SET_ATTITUDE_TARGET the core sent: time, NED/FRD quaternion, thrust, type_mask."""

    t_s: float
    q_ned_frd_wxyz: tuple[float, float, float, float]
    thrust: float
    type_mask: int


@dataclass
class _PendingCommand:
    command: Px4Command
    msg_id: int
    params: tuple[float, ...]
    sent_s: float
    attempts: int


@dataclass(order=True)
class _Delivery:
    t_s: float
    order: int
    data: bytes = field(compare=False)


class VirtualFlight:
    """One landing: ``VirtualFlight(cfg, world).run(max_time_s)`` returns the REPORT dict (the
    service's keys, plus ``truth`` from the world and ``faults``)."""

    def __init__(
        self,
        cfg: ServiceConfig,
        world: MockWorld,
        *,
        auto_start: bool = True,
        compute_factor: float = 1.0,
        compute_s: float | None = None,
        faults: Faults | None = None,
        planner: Any = None,
        compile_nmpc: bool = True,
        log: Callable[[str], None] | None = None,
        signing_key: bytes | None = None,
    ) -> None:
        """``planner``: a prebuilt, warmed-up planner for ``cfg`` (reused between flights) or None
        (built here, as the service's worker builds it); ``signing_key``: a MAVLink 2 signed link
        (32 bytes): the world's telemetry is signed with it (link id 1, as the fault proxy signs
        PX4's), the core's messages too, and the core's decoder rejects what is not."""
        if not (math.isfinite(compute_factor) and compute_factor > 0):
            raise ValueError("compute_factor must be > 0")
        self.cfg = cfg
        self.world = world
        self.faults = faults or Faults()
        self.flog = FaultLog()
        self.compute_factor = compute_factor
        self.compute_s = compute_s
        self._log = log
        self.t = float(world.t_s)
        self.core = GuidanceCore(cfg, auto_start=auto_start, t0_s=self.t, compile_nmpc=compile_nmpc)
        if planner is None:
            planner = make_planner(cfg)
            planner.warm_up()
        else:  # a shared planner must plan for the vehicle this core models (its rotor bounds differ)
            mine, its = self.core.params, planner.scenario.params
            same = (its.mass_kg, its.inertia_kgm2, its.drag_n_per_mps) == (
                mine.mass_kg,
                mine.inertia_kgm2,
                mine.drag_n_per_mps,
            )
            if not same:
                raise ValueError(f"the planner plans for another vehicle ({its}) than the core ({mine})")
        self.planner = planner
        self.signing_key = signing_key
        self.decoder = Decoder(
            DecoderConfig(
                vehicle_system_id=cfg.vehicle.system_id,
                autopilot_component_id=cfg.vehicle.component_id,
                carrier_system_id=cfg.carrier.system_id,
                carrier_frame=cfg.carrier.frame,  # type: ignore[arg-type]
            ),
            signing_key=signing_key,
        )
        self.encoder = Encoder(cfg.vehicle.system_id, signing_key=signing_key)
        vid = cfg.vehicle  # the intruder: no key, the vehicle's ids
        self._intruder = mavlink2.MAVLink(None, srcSystem=vid.system_id, srcComponent=vid.component_id)
        self._next_intruder_s = -math.inf
        self._pre_offboard_hb: OutMsg | None = None  # PX4's last heartbeat before OFFBOARD
        self._stale_hb_due: float | None = None
        self._gcs = Encoder(GCS_SYSID, GCS_COMPID)
        self._world_enc: dict[tuple[int, int], Encoder] = {}
        self._world_frames = Decoder()  # the mock side's frame parser
        self._to_world: list[_Delivery] = []
        self._order = 0
        self._reply: tuple[float, PlanReply] | None = None
        self._served = 0
        self._commands: list[_PendingCommand] = []
        self._tick_due = False
        self._last_tick = -math.inf
        self._next_hb = self.t
        self.setpoints: list[SentSetpoint] = []
        self.pilot = PilotMessenger()  # what the ground station is told, as the service tells it
        self.gcs: list[GcsMessage] = []  # the pilot's messages as they reached the vehicle
        self._events_seen = 0
        self._next_pilot_s = self.t + PILOT_PERIOD_S
        self.sq_err_true: list[float] = []
        self.err_t: list[tuple[float, str, bool]] = []  # (t, mission state, terminal) per sample
        self.rehearsal_err_true: list[FloatArray] = []  # true lander - (true pad + clearance), ENU m
        self.closest_above_pad_m = math.inf  # lowest true height above the pad while engaged near it
        self._lander_pos: FloatArray | None = None
        self._carrier_pos: FloatArray | None = None
        self._wall0 = time.perf_counter()
        self.stop_reason = ""

    # ------------------------------------------------------------------ world -> core
    def _pack_world(self, o: OutMsg) -> bytes:
        key = (o.src_system, o.src_component)
        enc = self._world_enc.get(key)
        if enc is None:
            enc = self._world_enc[key] = Encoder(
                o.src_system, o.src_component, signing_key=self.signing_key, signing_link_id=1
            )
        return enc.pack(o.msg)

    def _intrude(self) -> None:
        """One unsigned packet claiming to be the vehicle (as the fault proxy's ``--intruder``)."""
        mav = self._intruder
        if self.flog.intruder % 2 == 0:  # PX4 in POSCTL: would read as the pilot taking over
            msg = mav.heartbeat_encode(2, 12, 157, 3 << 16, 4)
        else:  # the vehicle 70 m away
            msg = mav.local_position_ned_encode(0, 50.0, 50.0, -10.0, 5.0, 5.0, 0.0)
        self.flog.intruder += 1
        for ev in self.decoder.feed_datagram(bytes(msg.pack(mav)), self.t):
            self._on_event(ev)

    def _from_world(self, outs: list[OutMsg]) -> None:
        for o in outs:
            mtype = o.msg.get_type()
            self._watch(o, mtype)
            if o.src_system == self.cfg.vehicle.system_id and self._in_window(self.faults.cut_vehicle):
                self.flog.dropped_vehicle += 1
                continue
            if o.src_system == self.cfg.carrier.system_id and self._in_window(self.faults.cut_carrier):
                self.flog.dropped_carrier += 1
                continue
            if o.src_system == self.cfg.carrier.system_id:
                self._swerve(o.msg, mtype)
            for ev in self.decoder.feed_datagram(self._pack_world(o), self.t):
                self._on_event(ev)

    def _on_event(self, ev: Any) -> None:
        core = self.core
        if isinstance(ev, CarrierState):
            core.on_carrier(ev)
        elif isinstance(ev, VehicleState):
            core.on_vehicle(ev)
            if ev.source_message in ("ATTITUDE_QUATERNION", "ODOMETRY"):
                self._tick_due = True
        elif isinstance(ev, StatusText):
            core.on_status_text(ev)
        elif isinstance(ev, SetpointEcho):
            core.on_setpoint_echo(ev)
        elif isinstance(ev, CommandAck):
            self._on_ack(ev)

    def _watch(self, o: OutMsg, mtype: str) -> None:
        m = o.msg
        if mtype == "HEARTBEAT" and o.src_system == 1 and self.flog.trigger_offboard_s is None:
            if (int(m.custom_mode) >> 16) & 0xFF == PX4_OFFBOARD_MAIN:
                self.flog.trigger_offboard_s = self.t
            elif o.src_component == 1:
                self._pre_offboard_hb = o
        elif mtype == "COMMAND_ACK" and o.src_system == 1 and int(m.command) == MAV_CMD_DO_SET_MODE:
            st = self.faults.stale_heartbeat_s
            if st is not None and int(m.result) == 0 and self.flog.stale_heartbeat_s is None:
                self._stale_hb_due = self.t + st
        elif mtype == "LOCAL_POSITION_NED":
            p = np.array([float(m.y), float(m.x), -float(m.z)])  # NED -> ENU
            if o.src_system == 1:
                self._lander_pos = p
            elif o.src_system == 2:
                self._carrier_pos = p
            lp, cp = self._lander_pos, self._carrier_pos
            if self.flog.trigger_near_s is None and lp is not None and cp is not None:
                dz = lp[2] - cp[2]
                if 0.0 < dz < NEAR_HEIGHT_M and math.hypot(lp[0] - cp[0], lp[1] - cp[1]) < NEAR_RADIUS_M:
                    self.flog.trigger_near_s = self.t

    def _in_window(self, delay_dur: tuple[float, float] | None) -> bool:
        t0 = self.flog.trigger_offboard_s
        if t0 is None or delay_dur is None:
            return False
        return delay_dur[0] <= self.t - t0 < delay_dur[0] + delay_dur[1]

    def _swerve(self, m: Any, mtype: str) -> None:
        sw, t0 = self.faults.swerve, self.flog.trigger_near_s
        if sw is None or t0 is None or not 0.0 <= self.t - t0 < sw[1]:
            return
        off = sw[0] * math.sin(math.pi * (self.t - t0) / sw[1]) ** 2  # metres east
        if mtype in ("LOCAL_POSITION_NED", "ODOMETRY"):
            m.y = float(m.y) + off  # NED y = east
        elif mtype == "GLOBAL_POSITION_INT":
            m.lon = int(m.lon + off / (111320.0 * math.cos(math.radians(m.lat * 1e-7))) * 1e7)
        else:
            return
        self.flog.swerved += 1

    # ------------------------------------------------------------------ core -> world
    def _send(self, data: bytes, delay_s: float) -> None:
        if self.flog.killed_s is not None:
            return  # a dead process sends nothing
        self._order += 1
        heapq.heappush(self._to_world, _Delivery(self.t + delay_s, self._order, data))

    def _deliver(self, until_s: float | None = None) -> None:
        """Hand the world what has reached it by now (or by ``until_s``: on the way at the end)."""
        until = self.t if until_s is None else until_s
        while self._to_world and self._to_world[0].t_s <= until + 1e-9:
            d = heapq.heappop(self._to_world)
            outs: list[OutMsg] = []
            for m in self._world_frames.parse_frames(d.data):
                self._watch_pilot(m)
                outs += self.world.handle(m, self.t)
            self._from_world(outs)

    def _watch_pilot(self, m: Any) -> None:
        if m.get_srcComponent() != self.encoder.component_id:
            return
        mtype = m.get_type()
        if mtype == "STATUSTEXT":
            self.gcs.append(GcsMessage(self.t, int(m.severity), str(m.text)))
        elif mtype == "NAMED_VALUE_FLOAT":
            self.gcs.append(GcsMessage(self.t, None, str(m.name), float(m.value)))

    def _pilot_observe(self) -> None:
        evs = self.core.events
        for ev in evs[self._events_seen :]:
            if ev.kind not in QUIET_KINDS:  # as the service's event flush feeds its messenger
                self.pilot.observe(ev)
        self._events_seen = len(evs)

    def _pilot_send(self) -> None:
        """The service's pilot loop: distance and speed in, rate-limited messages out as bytes."""
        self._pilot_observe()
        enc = self.encoder
        for pm in self.pilot.drain(self.t):
            if isinstance(pm, PilotText):
                msg = enc.statustext(int(pm.severity), pm.text)
            else:
                msg = enc.named_value_float(pm.name, pm.value, int(self.t * 1000))
            self._send(enc.pack(msg), COMMAND_DELAY_S)

    def _command(self, cmd: Px4Command) -> None:
        mid, params = _COMMAND_LONG[cmd]
        self._commands = [c for c in self._commands if c.msg_id != mid]
        self._commands.append(_PendingCommand(cmd, mid, params, self.t, 1))
        self._send(self.encoder.pack(self.encoder.command_long(mid, params)), COMMAND_DELAY_S)

    def _on_ack(self, ack: CommandAck) -> None:
        me = (self.encoder.system_id, self.encoder.component_id)
        for c in list(self._commands):
            if ack.command == c.msg_id and ack.is_for(*me) and ack.result != MAV_RESULT_IN_PROGRESS:
                self._commands.remove(c)
                detail = (
                    "" if ack.accepted else f"command {c.msg_id} rejected: {ack.result_name} ({ack.result})"
                )
                self.core.on_command_result(self.t, c.command, ack.accepted, detail)

    def _command_timeouts(self) -> None:
        timeout = self.cfg.timeouts.command_ack_s
        for c in list(self._commands):
            if self.t - c.sent_s < timeout:
                continue
            if not self.core.command_wanted(c.command):
                self._commands.remove(c)
                self.core.on_command_result(self.t, c.command, False, f"command {c.msg_id}: no longer wanted")
            elif c.attempts < 2:  # one retry, as the service's commands
                c.attempts += 1
                c.sent_s = self.t
                msg = self.encoder.command_long(c.msg_id, c.params, confirmation=c.attempts - 1)
                self._send(self.encoder.pack(msg), COMMAND_DELAY_S)
            else:
                self._commands.remove(c)
                self.core.on_command_result(
                    self.t,
                    c.command,
                    False,
                    f"command {c.msg_id}: no COMMAND_ACK after 2 attempts x {timeout} s",
                )

    # ------------------------------------------------------------------ planner
    def _submit(self, req: PlanRequest | None) -> None:
        if req is None:
            return
        fail_after = self.cfg.faults.planner_fail_after
        delay, rep = answer_on_modelled_clock(
            self.planner, req, self.compute_s, self.compute_factor, 0 <= fail_after <= self._served
        )
        self._served += 1
        self._reply = (self.t + delay, rep)

    def _planner_turn(self) -> None:
        if self._reply is not None and self._reply[0] <= self.t + 1e-9:
            rep = self._reply[1]
            self._reply = None
            self.core.on_plan_reply(self.t, rep)
            self._submit(self.core.plan_request(self.t))

    # ------------------------------------------------------------------ the loop
    def _tick(self) -> None:
        core = self.core
        n_ref = len(core.rec.track_ref_now)
        out: TickOutput = core.tick(self.t)
        if len(core.rec.track_ref_now) > n_ref:
            # the core measured tracking (its measurement against the reference at the measurement's
            # time) and kept the reference now: against it the true position now (against the
            # reference at the measurement's time it charged the telemetry's age, ~12 ms x the
            # speed, as tracking error: 0.5-1 cm of paper-2/4's 4-6 cm)
            ref = np.asarray(core.rec.track_ref_now[-1])
            self.sq_err_true.append(float(np.sum((self.world.vehicle.true_state[0:3] - ref) ** 2)))
            self.err_t.append((self.t, core.mission.state.value, core.terminal))
        if core.mission.engaged:  # how close above the pad it came (within 1 m of its centre)
            rel_true = self.world.vehicle.true_state[0:3] - self.world.carrier.pad_position_m(self.t)
            if float(np.linalg.norm(rel_true[0:2])) < 1.0:
                self.closest_above_pad_m = min(self.closest_above_pad_m, float(rel_true[2]))
            if core.mission.state == State.REHEARSE:  # station keeping on the mock's truth
                self.rehearsal_err_true.append(rel_true - np.array([0.0, 0.0, core.rehearsal_clearance_m]))
        for cmd in out.commands:
            self._command(cmd)
        self._submit(out.plan_request)
        sp = out.setpoint
        if sp is not None:
            msg = self.encoder.attitude_target(
                sp.q_enu_flu_wxyz,
                sp.thrust_norm,
                target_system=self.cfg.vehicle.system_id,
                target_component=self.cfg.vehicle.component_id,
                time_boot_ms=int(self.t * 1000),
            )
            self._send(self.encoder.pack(msg), TICK_DELAY_S)
            rec = core.rec
            if self.setpoints and rec.setpoints_sent > 0:
                rec.stream_time_s += self.t - self.setpoints[-1].t_s
            rec.setpoints_sent += 1
            rec.latency_ms.append(TICK_DELAY_S * 1e3)
            self.setpoints.append(
                SentSetpoint(self.t, tuple(float(a) for a in msg.q), float(msg.thrust), int(msg.type_mask))  # type: ignore[arg-type]
            )
            self.flog.last_setpoint_s = self.t

    def run(self, max_time_s: float) -> dict[str, Any]:
        """Fly until a final state has lingered (``mission.final_linger_s``, PX4 out of OFFBOARD
        for HOLD) or ``max_time_s`` of virtual time; returns the report."""
        cfg = self.cfg
        dt = self.world.cfg.physics_dt_s
        period = CONTROL_PERIOD_MARGIN / cfg.rates.control_hz
        core = self.core
        core.on_planner_ready(self.t, 0.0, 0.0)
        t_end = self.t + max_time_s
        final_since: float | None = None
        while self.t < t_end:
            self.t = self.world.t_s + dt
            self._from_world(self.world.advance(self.t))
            self.t = self.world.t_s
            fl = self.flog
            self._deliver()
            ks, t_off = self.faults.kill_s, fl.trigger_offboard_s
            if fl.killed_s is None and ks is not None and t_off is not None and self.t - t_off >= ks:
                fl.killed_s = self.t
            if fl.killed_s is not None:  # the world flies on without the companion
                if not self._mock_armed():
                    self.stop_reason = "killed; PX4 disarmed"
                    break
                continue
            self._planner_turn()
            self._command_timeouts()
            if self.t >= self._next_hb:
                self._next_hb = self.t + 1.0 / cfg.rates.heartbeat_hz
                self._send(self.encoder.pack(self.encoder.heartbeat()), COMMAND_DELAY_S)
            since = self.t - self._last_tick
            if (self._tick_due and since >= period * CONTROL_MIN_GAP) or since >= period:
                self._tick_due = False
                self._last_tick = self.t
                self._tick()
                self._pilot_observe()
            if self.t >= self._next_pilot_s:
                self._next_pilot_s += PILOT_PERIOD_S
                dv = core.pad_distance(self.t)
                if dv is not None:
                    self.pilot.values(self.t, *dv)
                self._pilot_send()
            fs = self.faults.pilot_switch_s
            t_off = self.flog.trigger_offboard_s
            if self._stale_hb_due is not None and self.t >= self._stale_hb_due and self._pre_offboard_hb:
                self._stale_hb_due = None
                self.flog.stale_heartbeat_s = self.t
                for ev in self.decoder.feed_datagram(self._pack_world(self._pre_offboard_hb), self.t):
                    self._on_event(ev)
            if self.faults.intruder_hz > 0 and t_off is not None and self.t >= self._next_intruder_s:
                self._next_intruder_s = max(self._next_intruder_s, t_off) + 1.0 / self.faults.intruder_hz
                self._intrude()
            if (
                fs is not None
                and t_off is not None
                and self.flog.pilot_switch_s is None
                and self.t - t_off >= fs
            ):
                msg = self._gcs.command_long(MAV_CMD_DO_SET_MODE, (_CUSTOM, HOLD_MAIN, HOLD_SUB), 1, 1)
                self.world.handle(msg, self.t)
                self.flog.pilot_switch_s = self.t
            if core.gave_up is not None:
                self.stop_reason = core.gave_up
                break
            if core.mission.final:
                final_since = final_since if final_since is not None else self.t
                settled = core.mission.state not in (State.HOLD, State.REHEARSED) or self._out_of_offboard()
                if self.t - final_since >= cfg.mission.final_linger_s and settled:
                    self.stop_reason = f"final state {core.mission.final_state_name}"
                    break
        else:
            self.stop_reason = "timeout"
        if self.flog.killed_s is None:  # the last texts (LANDED, HOLD ...), as the service's exit
            self._pilot_send()
            self._deliver(math.inf)
        return self.report()

    def _mock_armed(self) -> bool:
        return bool(self.world.armed)

    def _out_of_offboard(self) -> bool:
        v = self.core.vehicle
        return v is not None and v.mode is not None and v.mode.main != PX4_OFFBOARD_MAIN

    def report(self) -> dict[str, Any]:
        core = self.core
        dec = self.decoder.counters
        w = self.world
        d = report_dict(
            core,
            final_state=core.mission.final_state_name or "aborted",
            duration_s=self.t - core.t0_s,
            malformed=dec.malformed(),
            counters={"decoder": dec.as_dict()},
            extra={
                "stop_reason": self.stop_reason,
                "foreign_messages": dec.foreign_system,
                "unknown_messages": dec.unknown_msgid,
                "bad_signature": dec.bad_signature,
            },
        )
        d["truth"] = {
            "crashed": bool(w.crashed),
            "crash_reason": w.crash_reason,
            "touchdown": bool(w.touchdown),
            "touchdown_speed_mps": w.touchdown_speed_mps,
            "max_ground_impact_mps": float(w.max_ground_impact_mps),
            "tracking_rmse_m": float(math.sqrt(np.mean(self.sq_err_true))) if self.sq_err_true else None,
            "closest_above_pad_m": None if math.isinf(self.closest_above_pad_m) else self.closest_above_pad_m,
            "rehearsal_rms_m": (
                float(np.sqrt(np.mean(np.sum(np.square(self.rehearsal_err_true), axis=1))))
                if self.rehearsal_err_true
                else None
            ),
        }
        d["faults"] = {k: v for k, v in vars(self.flog).items()}
        d["compute_factor"] = self.compute_factor
        d["compute_s"] = self.compute_s
        d["wall_s"] = time.perf_counter() - self._wall0
        return d


def with_airframe(config: dict[str, Any], mock_argv: Sequence[str]) -> dict[str, Any]:
    """A service config document (as ``config_from_dict`` takes) that models the vehicle the mock
    of ``avc-lander mock`` arguments ``mock_argv`` flies (its profile's ``service_airframe`` and
    attitude gain), where it does not say these itself."""
    from companion.launcher import service_airframe_for, service_attitude_p_gain_for

    vehicle = dict(config.get("vehicle", {}))
    vehicle.setdefault("attitude_p_gain", service_attitude_p_gain_for(mock_argv))
    airframe = service_airframe_for(mock_argv)
    if airframe:
        vehicle.setdefault("airframe", airframe)
    return {**config, "vehicle": vehicle}


def mock_world(argv: list[str], log: Callable[[str], None] | None = None) -> MockWorld:
    """A MockWorld from ``avc-lander mock`` arguments (same defaults, same checks), e.g.
    ``mock_world(["--scenario", "paper-4", "--seed", "1"])``."""
    import argparse

    from mav_link.mock.cli import add_arguments, build_world

    parser = argparse.ArgumentParser(prog="mock")
    add_arguments(parser)
    return build_world(parser.parse_args(argv), log or (lambda _s: None))


def answer_on_modelled_clock(
    planner: Any,
    req: PlanRequest,
    compute_s: float | None,
    compute_factor: float = 1.0,
    injected_failure: bool = False,
) -> tuple[float, PlanReply]:
    """A plan request answered in process, with the delay (s, on the modelled clock) after which
    the reply is due: ``compute_s`` where given, else the measured compute time x
    ``compute_factor``; the reply carries that delay as its compute time (what the core waited
    for). The request's budget is on the same clock: dropped for a fixed compute time (the same
    iterations on every machine: deterministic), divided by the factor for a measured one."""
    if req.budget_s is not None:
        budget = None if compute_s is not None else req.budget_s / compute_factor
        req = dataclasses.replace(req, budget_s=budget)
    rep = answer(planner, req, injected_failure=injected_failure)
    delay = max(compute_s if compute_s is not None else rep.compute_ms / 1e3 * compute_factor, 0.0)
    if rep.compute_ms > 0:
        rep = dataclasses.replace(rep, compute_ms=delay * 1e3)
    return delay, rep


class CoreReplay:
    """The guidance core fed from a recorded log, nothing sent: every decoded state goes in as the
    service hands it over, the core ticks as the service's control loop would (on attitude /
    odometry samples, at least at ``rates.control_hz``, on the log's clock), its PX4 commands and
    setpoints are counted, never sent, and its plan requests are answered in process after their
    measured compute time (in log time), or after ``compute_s`` of log time where given (then
    unbudgeted, as :class:`VirtualFlight` with a modelled time: the same on every machine, however
    busy). Feed :meth:`on_event` and :meth:`advance` in log order."""

    def __init__(
        self,
        cfg: ServiceConfig,
        t0_s: float,
        planner: Any = None,
        compile_nmpc: bool = True,
        compute_s: float | None = None,
    ) -> None:
        self.cfg = cfg
        self.compute_s = compute_s
        self.core = GuidanceCore(cfg, auto_start=False, t0_s=t0_s, compile_nmpc=compile_nmpc)
        self._planner = planner
        self._period = CONTROL_PERIOD_MARGIN / cfg.rates.control_hz
        self._last_tick = -math.inf
        self._tick_due = False
        self._reply: tuple[float, PlanReply] | None = None
        self.ticks = 0
        self.setpoints = 0
        self.commands: dict[str, int] = {}
        self.plan_requests = 0
        self.core.on_planner_ready(t0_s, 0.0, 0.0)

    def on_event(self, ev: Any) -> None:
        core = self.core
        if isinstance(ev, CarrierState):
            core.on_carrier(ev)
        elif isinstance(ev, VehicleState):
            core.on_vehicle(ev)
            self._tick_due = self._tick_due or ev.source_message in ("ATTITUDE_QUATERNION", "ODOMETRY")
        elif isinstance(ev, StatusText):
            core.on_status_text(ev)
        elif isinstance(ev, SetpointEcho):
            core.on_setpoint_echo(ev)

    def _request(self, req: PlanRequest | None, t: float) -> None:
        if req is None:
            return
        if self._planner is None:
            self._planner = make_planner(self.cfg)
            self._planner.warm_up()
        self.plan_requests += 1
        delay, rep = answer_on_modelled_clock(self._planner, req, self.compute_s)
        self._reply = (t + delay, rep)

    def advance(self, t: float) -> None:
        """Log time ``t`` reached: deliver a due plan, tick when the service would."""
        if self._reply is not None and self._reply[0] <= t:
            rep = self._reply[1]
            self._reply = None
            self.core.on_plan_reply(t, rep)
            self._request(self.core.plan_request(t), t)
        since = t - self._last_tick
        if (self._tick_due and since >= self._period * CONTROL_MIN_GAP) or (
            since >= self._period and self.core.vehicle is not None
        ):
            self._tick_due = False
            self._last_tick = t
            out = self.core.tick(t)
            self.ticks += 1
            self.setpoints += out.setpoint is not None
            for c in out.commands:
                self.commands[c.value] = self.commands.get(c.value, 0) + 1
            self._request(out.plan_request, t)

    def summary(self) -> dict[str, Any]:
        """The core's report (REPORT.json's keys; nothing was sent) plus what it would have sent."""
        d = report_dict(
            self.core,
            final_state=self.core.mission.final_state_name or self.core.mission.state.value,
            duration_s=(self.core.last_tick_s or self.core.t0_s) - self.core.t0_s,
            malformed=0,
            counters={},
        )
        d["ticks"] = self.ticks
        d["setpoints_computed_not_sent"] = self.setpoints
        d["commands_not_sent"] = dict(self.commands)
        d["plan_requests"] = self.plan_requests
        return d
