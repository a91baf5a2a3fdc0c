"""``run_one(case) -> RunOutcome``: the campaign's ONE entry into the simulation.

Everything else in the campaign (sampling, Dask, storage, reports) knows only :class:`CaseSpec` and
:class:`RunOutcome`. A run is one closed-loop landing of the service's real guidance core
(:class:`companion.guidance.GuidanceCore`, driven by :class:`companion.virtual.VirtualFlight` as
``avc-lander sim`` drives it: MAVLink bytes in memory, PX4 commands and their ACKs, the mission
state machine and every watchdog) against the mock's world (:class:`mav_link.mock.px4_behaviour.
MockWorld`, the case's ``profile``: ``ideal`` or ``px4-sih``) in virtual time. Nothing of the
landing is re-implemented here. How each parameter is expressed:

* start (horizontal, bearing, height from the pad): the world's start state (airborne, hovering,
  armed in AUTO.LOITER, as ``avc-lander mock``);
* carrier motion (static / straight / circle / straight-turn-straight): the world's carrier; the
  core only sees its telemetry and estimates the motion itself (a turn is not announced);
* wind (speed, direction) and gusts: :class:`mav_link.mock.vehicle.Disturbances`;
* mass error: ``Disturbances.mass_error_fraction``; inertia error: the world's true inertia
  (the ideal vehicle's params, the sih airframe's ``inertia_kgm2``), the core keeps the nominal;
* hover-thrust error: the true hover throttle is nominal x (1 + mass error) x (1 + error): the
  ideal vehicle's hover throttle, the sih airframe's ``rotor_thrust_max_n / (1 + error)``; the
  core starts from its configured hover thrust and estimates it in flight;
* command latency: ``Disturbances.latency_s``; telemetry latency: every message from the world
  (telemetry and COMMAND_ACKs) reaches the core that much later (:class:`_LinkedFlight`);
* estimate quality: ``mocap`` -> the mock's ``vision`` estimator, ``gps`` -> its ``gps`` estimator
  (EKF2-like origin error; the carrier's own origin stays where ``mock_world`` puts it, at the
  base scenario's carrier start; the ideal profile has no gps estimator: then a shared-frame
  estimate, listed unsupported), each
  with the case's noise and wandering bias (``pos_noise_m``, ``vel_noise_mps``,
  ``pos_bias_std_m``, ``pos_bias_time_constant_s``); attitude / rate noise: ``Disturbances``;
* link dropout: both directions of the vehicle's link cut for ``dropout_s``, ``dropout_at_s``
  after the first OFFBOARD heartbeat (:class:`companion.virtual.Faults` ``cut_vehicle``; the
  service's watchdogs react as they would);
* compute factor: modelled, not measured, so that a run replays exactly: every plan is answered
  ``compute_s = factor x replan_base_ms`` after its request (VirtualFlight's ``compute_s``; the
  core rejects a late one as the service does), and every setpoint reaches the vehicle
  ``factor x nmpc_base_ms`` later on top of the command latency;
* replan / control rates: the service config's ``[rates]``; ``max_time_s``: the flight's limit.

What the world cannot express is listed in ``RunOutcome.unsupported`` (never silently ignored).
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections import deque
from dataclasses import dataclass
from typing import Any

import numpy as np

from companion.campaign.spec import CaseSpec, RunOutcome
from planning.carrier import CarrierMotion, CircleCarrier, ConstantVelocityCarrier, StaticCarrier
from planning.model import FloatArray


@dataclass(frozen=True)
class TurningCarrier:
    """Straight at ``speed_mps`` on ``heading0_rad``, then from ``turn_at_s`` a coordinated turn
    of ``turn_angle_rad`` at ``turn_rate_radps`` (> 0), then straight again. z-up ENU, plan clock."""

    position0_m: tuple[float, float, float]
    speed_mps: float
    heading0_rad: float
    turn_at_s: float
    turn_angle_rad: float
    turn_rate_radps: float

    def _state(self, t_s: float) -> tuple[FloatArray, float, float]:
        """(position, heading, signed yaw rate) at ``t_s``."""
        v, h0 = self.speed_mps, self.heading0_rad
        p0 = np.array(self.position0_m, dtype=float)
        t1 = self.turn_at_s
        if t_s <= t1 or self.turn_angle_rad == 0.0 or v == 0.0:
            return p0 + v * t_s * np.array([math.cos(h0), math.sin(h0), 0.0]), h0, 0.0
        p1 = p0 + v * t1 * np.array([math.cos(h0), math.sin(h0), 0.0])
        w = math.copysign(self.turn_rate_radps, self.turn_angle_rad)
        t2 = t1 + abs(self.turn_angle_rad) / self.turn_rate_radps
        tau = min(t_s, t2) - t1
        h = h0 + w * tau
        p = p1 + (v / w) * np.array([math.sin(h) - math.sin(h0), -(math.cos(h) - math.cos(h0)), 0.0])
        if t_s <= t2:
            return p, h, w
        return p + v * (t_s - t2) * np.array([math.cos(h), math.sin(h), 0.0]), h, 0.0

    def position_m(self, t_s: float) -> FloatArray:
        return self._state(t_s)[0]

    def velocity_mps(self, t_s: float) -> FloatArray:
        _, h, _ = self._state(t_s)
        return self.speed_mps * np.array([math.cos(h), math.sin(h), 0.0])

    def acceleration_mps2(self, t_s: float) -> FloatArray:
        _, h, w = self._state(t_s)
        return self.speed_mps * w * np.array([-math.sin(h), math.cos(h), 0.0])


def carrier_for(case: CaseSpec) -> CarrierMotion:
    """The carrier's true motion: its reference point at ``(0, 0, altitude)`` at t = 0."""
    a0 = (0.0, 0.0, case.carrier_altitude_m)
    psi = math.radians(case.carrier_heading_deg)
    v = case.carrier_speed_mps
    if case.carrier_motion == "static" or v == 0.0:
        return StaticCarrier(a0)
    if case.carrier_motion == "straight":
        return ConstantVelocityCarrier(a0, (v * math.cos(psi), v * math.sin(psi), 0.0))
    if case.carrier_motion == "circle":
        r = case.circle_radius_m
        d = 1 if case.circle_ccw else -1  # centre on the left (ccw) or the right (cw) of the heading
        centre = (-d * r * math.sin(psi), d * r * math.cos(psi), a0[2])
        return CircleCarrier(centre, r, v, psi - d * math.pi / 2, d)
    return TurningCarrier(
        a0, v, psi, case.turn_at_s, math.radians(case.turn_angle_deg), math.radians(case.turn_rate_degps)
    )


def _enu(r: float, deg: float) -> tuple[float, float]:
    a = math.radians(deg)
    return r * math.cos(a), r * math.sin(a)


def start_state_for(case: CaseSpec, params: Any, pad_offset_m: Any) -> FloatArray:
    """The lander's start: hovering at the case's offset from the pad at t = 0."""
    pad0 = carrier_for(case).position_m(0.0) + np.asarray(pad_offset_m, dtype=float)
    dx, dy = _enu(case.start_horizontal_m, case.carrier_heading_deg + case.start_bearing_deg)
    return np.asarray(
        params.hover_state([pad0[0] + dx, pad0[1] + dy, pad0[2] + case.start_height_m]), dtype=float
    )


def unsupported_for(case: CaseSpec) -> tuple[str, ...]:
    """The case's parameters the mock world cannot express (reported, never ignored)."""
    out = []
    if case.estimate == "gps" and case.profile == "ideal":
        out.append(
            "estimate=gps: the ideal profile has no EKF2-like gps estimator, so no local-origin error;"
            " flown with a shared-frame estimate with the case's gps noise and wandering bias"
        )
    return tuple(out)


def _world(case: CaseSpec) -> Any:
    """The mock's world for the case: ``mock_world`` for the profile and its checks, then the
    case's start, carrier, disturbances and true vehicle on top (see the module doc)."""
    from companion.virtual import mock_world
    from mav_link.mock.px4_behaviour import MockWorld
    from mav_link.mock.vehicle import Disturbances

    estimator = {"mocap": "vision", "gps": "gps"}.get(case.estimate, "truth")
    if estimator == "gps" and case.profile == "ideal":
        estimator = "vision"  # the ideal profile has no gps estimator (unsupported_for)
    base = mock_world(
        [
            "--scenario",
            case.base_scenario,
            "--profile",
            case.profile,
            "--estimator",
            estimator,
            "--seed",
            str(case.seed),
            "--noise",
            "1",
        ]
    )
    mc = base.cfg
    prof = mc.profile
    wx, wy = _enu(case.wind_speed_mps, case.wind_direction_deg)
    dist = dataclasses.replace(
        mc.disturbances,
        wind_mean_enu_mps=(wx, wy, 0.0),
        gust_std_mps=case.gust_std_mps,
        gust_time_constant_s=case.gust_time_constant_s,
        mass_error_fraction=case.mass_error,
        pos_noise_std_m=case.pos_noise_m if estimator == "truth" else 0.0,
        vel_noise_std_mps=case.vel_noise_mps if estimator == "truth" else 0.0,
        att_noise_std_rad=case.att_noise_rad,
        rate_noise_std_radps=case.rate_noise_radps,
        latency_s=(case.command_latency_ms + case.compute_factor * case.nmpc_base_ms) / 1e3,
    )
    assert isinstance(dist, Disturbances)
    ie = (1 + case.inertia_error_x, 1 + case.inertia_error_y, 1 + case.inertia_error_z)
    j = mc.params.inertia_kgm2
    params = dataclasses.replace(mc.params, inertia_kgm2=(j[0] * ie[0], j[1] * ie[1], j[2] * ie[2]))
    hover = mc.hover_thrust_normalized
    if prof is not None:
        est = prof.estimator
        if estimator != "truth":
            n, v, b = case.pos_noise_m, case.vel_noise_mps, case.pos_bias_std_m
            est = dataclasses.replace(
                est,
                pos_noise_m=(n, n),
                vel_noise_mps=(v, v),
                pos_bias_m=(b, b),
                bias_time_constant_s=case.pos_bias_time_constant_s,
            )
        a = prof.airframe
        ja = a.inertia_kgm2
        air = dataclasses.replace(
            a,
            inertia_kgm2=(ja[0] * ie[0], ja[1] * ie[1], ja[2] * ie[2]),
            rotor_thrust_max_n=a.rotor_thrust_max_n / (1 + case.hover_thrust_error),
        )
        prof = dataclasses.replace(prof, estimator=est, airframe=air)
    if prof is None or prof.vehicle_model != "sih":
        hover = hover * (1 + case.mass_error) * (1 + case.hover_thrust_error)
    cfg = dataclasses.replace(
        mc,
        params=params,
        start_state=start_state_for(case, mc.params, mc.pad_offset_enu_m),
        carrier=carrier_for(case),
        disturbances=dist,
        hover_thrust_normalized=hover,
        profile=prof,
    )
    return MockWorld(cfg)


def _linked_flight_class() -> Any:
    from companion.virtual import VirtualFlight

    class _LinkedFlight(VirtualFlight):
        """VirtualFlight whose vehicle link also has a telemetry latency (world -> core, every
        message) and cuts both directions during ``faults.cut_vehicle``."""

        telemetry_latency_s = 0.0
        # the true lander position relative to the pad centre just before the mock's touchdown
        # (on touchdown the mock locks the lander onto the pad centre)
        touchdown_rel_m: FloatArray | None = None
        touchdown_speed_mps = math.nan
        _rel_m: FloatArray | None = None
        _speed_mps = math.nan

        def _from_world(self, outs: list[Any]) -> None:
            w = self.world
            if self.touchdown_rel_m is None:
                if w.touchdown:
                    self.touchdown_rel_m = self._rel_m
                    self.touchdown_speed_mps = self._speed_mps
                else:
                    x = w.vehicle.true_state
                    self._rel_m = x[0:3] - w.carrier.pad_position_m(w.t_s)
                    self._speed_mps = float(np.linalg.norm(x[3:6] - w.carrier.pad_velocity_mps(w.t_s)))
            d = self.telemetry_latency_s
            if d <= 0:
                super()._from_world(outs)
                return
            q = self.__dict__.setdefault("_late", deque())
            if outs:
                q.append((self.t + d, outs))
            while q and q[0][0] <= self.t + 1e-9:
                super()._from_world(q.popleft()[1])

        def _send(self, data: bytes, delay_s: float) -> None:
            if self._in_window(self.faults.cut_vehicle):
                self.flog.dropped_vehicle += 1
                return
            super()._send(data, delay_s)

    return _LinkedFlight


# one planner per base scenario and process (building and warming it costs ~2 s; its convex
# problems are parametric in the start and the carrier, so every case of a scenario can share it)
_PLANNERS: dict[str, Any] = {}


def _service_config(case: CaseSpec) -> Any:
    """The service's defaults for the case, modelling the vehicle the profile flies (its
    ``service_airframe``: SIH's for px4-sih) as a user following the README would configure it."""
    from companion.config import load_config
    from mav_link.mock.profile import load_profile

    cfg = load_config(None)
    prof = load_profile(case.profile)
    return dataclasses.replace(
        cfg,
        scenario=case.base_scenario,
        vehicle=dataclasses.replace(
            cfg.vehicle, airframe=prof.service_airframe, attitude_p_gain=prof.attitude_p_gain
        ),
        rates=dataclasses.replace(cfg.rates, control_hz=case.control_hz, replan_hz=case.replan_hz),
    )


def _planner(cfg: Any) -> tuple[Any, float]:
    from companion.replanner import make_planner

    key = f"{cfg.scenario}|{cfg.limits}|{cfg.vehicle.airframe}"
    if key in _PLANNERS:
        return _PLANNERS[key], 0.0
    t0 = time.perf_counter()
    planner = make_planner(cfg)
    planner.warm_up()
    _PLANNERS[key] = planner
    return planner, time.perf_counter() - t0


_CRASH_CAUSES = (
    ("too fast", "touchdown_too_fast"),
    ("too tilted", "touchdown_too_tilted"),
    ("off the pad", "hit_carrier_off_pad"),
    ("from below or the side", "hit_carrier_from_below_or_side"),
    ("hit the ground", "hit_ground"),
    ("non-finite", "non_finite_state"),
    ("invalid state", "non_finite_state"),
)


def _crash_cause(events: tuple[str, ...]) -> str:
    for e in reversed(events):
        for text, key in _CRASH_CAUSES:
            if text in e:
                return key
    return "crash"


def _num(v: Any) -> float:
    return math.nan if v is None else float(v)


def run_one(case: CaseSpec) -> RunOutcome:
    """Fly ``case`` once: the guidance core against the mock's world in virtual time (module doc).

    Deterministic: the same case gives the same outcome (all randomness from ``case.seed``, the
    compute times modelled). Raises on a bug; the campaign turns that into an ``error`` outcome.
    """
    from companion.virtual import Faults

    w0 = time.perf_counter()
    cfg = _service_config(case)
    planner, setup_s = _planner(cfg)
    world = _world(case)
    faults = Faults(cut_vehicle=(case.dropout_at_s, case.dropout_s) if case.dropout_s > 0 else None)
    flight = _linked_flight_class()(
        cfg,
        world,
        compute_s=case.compute_factor * case.replan_base_ms / 1e3,
        faults=faults,
        planner=planner,
    )
    flight.telemetry_latency_s = case.telemetry_latency_ms / 1e3
    rep = flight.run(case.max_time_s)
    truth = rep["truth"]
    final = flight.core.mission.final_state_name or ""  # (the report says "aborted" when none)
    events = tuple(str(e) for e in rep.get("events", []))
    world_events = tuple(t for _, t in world.events)
    dx = dy = err = math.nan
    if truth["crashed"]:
        outcome, cause, detail = "crashed", _crash_cause((truth["crash_reason"],)), truth["crash_reason"]
    elif truth["touchdown"]:
        outcome, cause = "landed", ""
        rel = flight.touchdown_rel_m
        if rel is not None:
            dx, dy = float(rel[0]), float(rel[1])
            err = math.hypot(dx, dy)
        detail = next((t for t in reversed(world_events) if "touchdown on carrier pad" in t), "touchdown")
        if final != "landed":
            detail += f" (service final state: {final or 'none'})"
    elif final in ("aborted", "holding"):
        fired = [f.get("fault") for f in rep.get("failsafes", []) if isinstance(f, dict)]
        outcome = final
        cause = f"{'abort' if final == 'aborted' else 'hold'}:{fired[-1] if fired else 'mission'}"
        moves = rep.get("mission") or []
        detail = f"{moves[-1]['from']} -> {moves[-1]['to']}: {moves[-1]['why']}" if moves else final
    else:
        outcome, cause = "holding", "timeout"
        detail = (
            f"no final state after {case.max_time_s:g} s (mission state {flight.core.mission.state.value})"
        )
    nmpc = rep.get("nmpc_ms") or {}
    rp = rep.get("replan_ms") or {}
    failsafes = tuple(
        f"{f.get('fault')}: {f.get('decision')}" if isinstance(f, dict) else str(f)
        for f in rep.get("failsafes", [])
    )
    return RunOutcome(
        case_id=case.case_id,
        spec_hash=case.spec_hash,
        outcome=outcome,  # type: ignore[arg-type]
        cause=cause,
        detail=str(detail)[:300],
        touchdown_error_m=err,
        touchdown_dx_m=dx,
        touchdown_dy_m=dy,
        relative_speed_mps=flight.touchdown_speed_mps if outcome == "landed" else math.nan,
        tracking_rmse_m=_num(truth.get("tracking_rmse_m")),
        max_tilt_deg=_num(rep.get("max_tilt_deg")),
        t_end_s=float(rep.get("duration_s", math.nan)),
        failsafes=failsafes,
        nmpc_fallbacks=int(rep.get("nmpc_fallbacks", 0)),
        replans=int(rep.get("replans", 0)),
        replans_failed=int(rep.get("replans_failed", 0)) + int(rep.get("replans_late", 0)),
        nmpc_ms_p50=_num(nmpc.get("p50")),
        nmpc_ms_p99=_num(nmpc.get("p99")),
        replan_ms_p50=_num(rp.get("p50")),
        replan_ms_p99=_num(rp.get("p99")),
        replan_delay_ms=case.compute_factor * case.replan_base_ms,
        setup_s=setup_s,
        wall_s=time.perf_counter() - w0,
        unsupported=unsupported_for(case),
        events=(events + tuple(f"[mock] {t}" for t in world_events if "crash" in t or "touchdown" in t))[
            -60:
        ],
    )
