"""Typed service configuration (TOML), with defaults that fly the mock.

Every section and key is optional; unknown keys are errors (a typo must not silently fall back to a
default). A bad value raises :class:`planning.errors.InputError` naming the field, the value and the
rule, e.g. ``timeouts.vehicle_s = -1: must be > 0``.

Example (all defaults)::

    scenario = "paper-4"          # vehicle params + landing parameters (cone, NFZ, nodes, SCP)
    [vehicle]  system_id = 1, component_id = 1, hover_thrust = 0.5, motor_curve_k = 0.0
    [carrier]  system_id = 2, frame = "auto"
    [rates]    control_hz = 50, replan_hz = 10, replan_budget_s = 0.1, heartbeat_hz = 1, status_hz = 1
    [limits]   max_tilt_deg = 35, planning_margin_n = 0.3
    [timeouts] vehicle_s = 0.3, carrier_s = 0.5, replan_deadline_s = 0.25, max_replan_failures = 3 ...
    [mission]  go_around_attempts = 1, go_around_height_m = 1.0, carrier_deviation_m = 0.35 ...
    [signing]  key_file = ""     # MAVLink 2 signing key (32 bytes, hex or raw); "" = off
    [faults]   planner_fail_after = -1   # test hook: the worker fails every replan after N
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

from planning.errors import InputError

# the largest tilt a setpoint (and a plan) may ask for, deg: written once for the companion
# (config, safety gate, plan acceptance, preflight); tracking.nmpc.NmpcConfig keeps its own default
MAX_TILT_DEG = 35.0


@dataclass(frozen=True)
class VehicleConfig:
    """PX4 identity and its thrust map (normalized thrust that holds hover, motor curve)."""

    system_id: int = 1
    component_id: int = 1
    hover_thrust: float = 0.5
    motor_curve_k: float = 0.0
    estimate_hover_thrust: bool = True
    hover_thrust_band: float = 0.1  # the in-flight estimate stays within hover_thrust +- this
    # the state is predicted over its age plus this before the NMPC plans from it: the time from
    # a setpoint's send to PX4 acting on it beyond the telemetry's age (0 measured best on the mock)
    command_latency_s: float = 0.0
    # ... and over the setpoint round trip measured in flight from PX4's ATTITUDE_TARGET echo
    # (companion.link_latency): the link's latency both ways, which the receive times do not show
    measure_round_trip: bool = True
    # PX4's attitude P gain (1/s; MC_ROLL_P = MC_PITCH_P, 4.0 by default): the attitude setpoint
    # leads the NMPC's predicted attitude by 1 / this, so that PX4's P loop asks for the NMPC's rate
    attitude_p_gain: float = 4.0
    # the vehicle the service models (planner, NMPC, filter): a shipped airframe name or a TOML
    # path (planning.scenario.load_airframe); "" = the scenario's own [vehicle]
    airframe: str = ""


@dataclass(frozen=True)
class CarrierConfig:
    """Carrier identity; ``frame``: "auto" | "local" | "global" (see mav_link.codec.DecoderConfig)."""

    system_id: int = 2
    frame: str = "auto"
    model: str = "auto"  # "cv" | "ct" | "auto" (coordinated turn when the turn rate is significant)
    # the carrier filter's measurement noise, 1-sigma per axis (companion.carrier_estimator)
    pos_std_m: float = 0.02
    vel_std_mps: float = 0.05


@dataclass(frozen=True)
class RatesConfig:
    """Loop rates (Hz). The control loop ticks on fresh telemetry, at least at ``control_hz``."""

    control_hz: float = 50.0
    replan_hz: float = 10.0
    # a warm replan's compute budget (s): once an iterate meets (55) the SCP starts no iteration
    # that would end after it and answers with its newest usable iterate; the next replan continues the
    # iterations from it (real-time SCP). Why: on a computer 3x slower than this one's quiet
    # figures (2026-12-18), unbudgeted warm replans took 0.6-1.5 s beside the NMPC and arrived
    # late, three in a row aborted the landing. 0 = unbounded
    replan_budget_s: float = 0.1
    heartbeat_hz: float = 1.0
    status_hz: float = 1.0


@dataclass(frozen=True)
class LimitsConfig:
    """Setpoint limits (tilt, deg) and the planner's rotor-thrust margin (N per rotor)."""

    max_tilt_deg: float = MAX_TILT_DEG
    max_rate_radps: float = 3.0
    planning_margin_n: float = 0.3
    landing_speed_mps: float = 1.5  # plans' speed relative to the carrier inside the landing cone
    # every setpoint must be safe to be the last one (companion.safety.HoldEnvelope): PX4 holds it
    # this long when the stream stops (>= COM_OF_LOSS_T + the link's latency; 0 = off), and held
    # from the current state the vehicle meets the surface below no faster than hold_impact_mps
    hold_s: float = 1.2
    hold_impact_mps: float = 1.0
    # the touchdown guard (companion.safety.HoldEnvelope again, on the state predicted to when the
    # setpoint acts): over the pad, held touchdown_react_s (the loop stalling a few ticks) and then
    # braked at touchdown_brake_mps2, every setpoint meets the pad no faster than
    # touchdown_impact_mps (below the 0.5 m/s that the mock calls a crash; 0 = off). Why: with
    # busy processes beside it the NMPC's last 0.2 m oscillated (thrust 0.23..0.70 of full, hover
    # 0.49) and met the pad at 0.58-0.78 m/s, 1 in 8 landings (2026-12-18)
    touchdown_impact_mps: float = 0.35
    touchdown_react_s: float = 0.2  # 0.1 caught too little: there the estimate ran 60-100 ms late
    touchdown_brake_mps2: float = 3.0
    # ... and off the pad (the position touchdown_react_s ahead further than
    # mission.touchdown_max_offset_m + 0.05 m from its centre) but over the carrier (within 1.5 m),
    # the same guard keeps the vehicle deck_clearance_m above the pad plane, and below that off
    # the deck (0 = off). Why: starved of compute (CI, replans 0.5 s, ticks 100-200 ms) the gate's hover
    # 0.2 m above the pad swung 0.24 m off its centre and down onto the deck: "hit the carrier off
    # the pad (0.36 m from its centre)"
    deck_clearance_m: float = 0.1


@dataclass(frozen=True)
class TimeoutsConfig:
    """Watchdogs (s). ``vehicle_s``: telemetry older -> HOLD; ``carrier_s``: carrier older -> ABORT;
    ``replan_deadline_s``: a plan arriving this long after its planned start is late (each request
    plans from the state predicted at its start, now + the expected compute time);
    ``max_replan_failures`` late or failed in a row -> ABORT."""

    vehicle_s: float = 0.3
    # far from the pad (APPROACH, GO_AROUND) a telemetry gap is ridden out on the last setpoint
    # (the hold envelope made it safe to be the last) until the telemetry is this old, then HOLD:
    # below PX4's COM_OF_LOSS_T (1 s) and the hold envelope's limits.hold_s (1.2 s). Near the pad
    # the HOLD is asked at vehicle_s; the telemetry back by vehicle_hold_s with PX4's last word
    # OFFBOARD (the request maybe lost in the same gap), the mission takes the vehicle back with a
    # go-around (companion.mission.Mission._resume_after_gap)
    vehicle_hold_s: float = 0.8
    carrier_s: float = 0.5
    replan_deadline_s: float = 0.25
    max_replan_failures: int = 3
    first_plan_s: float = 3.0  # after engagement, no usable plan within this -> ABORT
    wait_vehicle_s: float = 30.0
    wait_carrier_s: float = 30.0
    command_ack_s: float = 1.0
    planner_start_s: float = 60.0
    planner_hang_s: float = 2.5  # no answer this long: the worker is stuck (trips the watchdog)


@dataclass(frozen=True)
class MissionConfig:
    """Mission thresholds (SI). Touchdown = landed state ON_GROUND (or feet on the pad) with the
    relative position/velocity within these; disarm only then."""

    stream_before_offboard_s: float = 1.0
    go_around_attempts: int = 1
    go_around_height_m: float = 1.0  # above the pad, on top of the scenario's safe height
    go_around_time_s: float = 2.5
    min_plan_height_m: float = 0.15  # plans reaching below this (local z, m) are rejected
    go_around_clearance_m: float = 2.0  # below the pad and closer than this: step out sideways first
    carrier_deviation_m: float = 0.35  # carrier off the planned-for path during DESCEND -> ABORT
    carrier_reacquire_s: float = 3.0  # after a go-around, wait this long for the carrier, then HOLD
    touchdown_max_offset_m: float = 0.25
    touchdown_max_rel_speed_mps: float = 0.3
    touchdown_confirm_s: float = 0.3
    replan_min_remaining_s: float = 0.6
    terminal_height_m: float = 1.3  # below this above the pad (in the cone): terminal descent relative to it
    terminal_touchdown_speed_mps: float = 0.15
    # the terminal descent is refused (ABORT -> go-around) when its best duration still breaks the
    # pad clearance, acceleration or rotor-thrust limits by more than this (10 x m + m/s^2)
    terminal_violation_max: float = 0.5
    # the alignment gate: the terminal descent goes below align_height_m above the pad only with
    # the vehicle's position 0.4 s ahead (at its velocity across the pad) within align_offset_m of
    # the pad centre and slower than align_speed_mps across it; otherwise it hovers at the gate
    # until it is (a gust near the pad: touchdown sliding); past the gate it is committed
    align_height_m: float = 0.2
    align_offset_m: float = 0.1
    align_speed_mps: float = 0.35
    commit_s: float = 1.0  # descent this close to the planned touchdown: replan faults do not abort
    commit_height_m: float = 0.3
    hold_hover_s: float = 3.0  # hold-here plans are this long and refreshed before they end
    final_linger_s: float = 1.0  # keep running this long after a final state (report the aftermath)
    # rehearsal (0 = off: a real touchdown): the whole landing is flown to a point this far above
    # the pad centre, which is then held relative to the moving pad for rehearsal_hold_s; then
    # the vehicle climbs away (as a go-around) and PX4 is asked to HOLD; final state "rehearsed".
    # The field step before a first real touchdown on a moving carrier (deploy/README.md), and
    # the only landing two simulated PX4 (SIH) vehicles can fly: they never touch
    rehearsal_clearance_m: float = 0.0
    rehearsal_hold_s: float = 8.0
    # in DISARM this long with PX4 refusing ("not landed") while the pad is shown to carry the
    # vehicle (companion.touchdown.SupportWitness) -> disarm with force (21196); 0 = never force
    force_disarm_after_s: float = 2.0


@dataclass(frozen=True)
class SigningConfig:
    key_file: str = ""


@dataclass(frozen=True)
class FaultsConfig:
    """Test hooks (off by default): the planner worker fails every request after this many."""

    planner_fail_after: int = -1


@dataclass(frozen=True)
class ServiceConfig:
    scenario: str = "paper-4"
    vehicle: VehicleConfig = field(default_factory=VehicleConfig)
    carrier: CarrierConfig = field(default_factory=CarrierConfig)
    rates: RatesConfig = field(default_factory=RatesConfig)
    limits: LimitsConfig = field(default_factory=LimitsConfig)
    timeouts: TimeoutsConfig = field(default_factory=TimeoutsConfig)
    mission: MissionConfig = field(default_factory=MissionConfig)
    signing: SigningConfig = field(default_factory=SigningConfig)
    faults: FaultsConfig = field(default_factory=FaultsConfig)


# ---------------------------------------------------------------------------------------- rules
# (section, key) -> (predicate, rule text)
_Rule = tuple[Any, str]
_RULES: dict[tuple[str, str], _Rule] = {
    ("vehicle", "system_id"): (lambda v: 1 <= v <= 255, "must be in 1..255"),
    ("vehicle", "component_id"): (lambda v: 0 <= v <= 255, "must be in 0..255"),
    ("vehicle", "hover_thrust"): (lambda v: 0.05 <= v <= 0.95, "must be in [0.05, 0.95]"),
    ("vehicle", "motor_curve_k"): (lambda v: 0.0 <= v <= 1.0, "must be in [0, 1]"),
    ("vehicle", "hover_thrust_band"): (lambda v: 0.01 <= v <= 0.5, "must be in [0.01, 0.5]"),
    ("vehicle", "command_latency_s"): (lambda v: 0.0 <= v <= 0.2, "must be in [0, 0.2]"),
    ("vehicle", "attitude_p_gain"): (lambda v: 1.0 <= v <= 12.0, "must be in [1, 12] (PX4's MC_ROLL_P)"),
    ("carrier", "system_id"): (lambda v: 1 <= v <= 255, "must be in 1..255"),
    ("carrier", "frame"): (lambda v: v in ("auto", "local", "global"), 'must be "auto", "local" or "global"'),
    ("carrier", "model"): (lambda v: v in ("auto", "cv", "ct"), 'must be "auto", "cv" or "ct"'),
    ("carrier", "pos_std_m"): (lambda v: 0 < v <= 10, "must be in (0, 10]"),
    ("carrier", "vel_std_mps"): (lambda v: 0 < v <= 10, "must be in (0, 10]"),
    ("rates", "control_hz"): (lambda v: 20.0 <= v <= 500.0, "must be in [20, 500]"),
    ("rates", "replan_hz"): (lambda v: 0.5 <= v <= 50.0, "must be in [0.5, 50]"),
    ("rates", "replan_budget_s"): (
        lambda v: v == 0.0 or 0.01 <= v <= 2.0,
        "must be 0 (unbounded) or in [0.01, 2]",
    ),
    ("rates", "heartbeat_hz"): (lambda v: 0.2 <= v <= 10.0, "must be in [0.2, 10]"),
    ("rates", "status_hz"): (lambda v: 0.1 <= v <= 20.0, "must be in [0.1, 20]"),
    ("limits", "max_tilt_deg"): (lambda v: 5.0 <= v <= 60.0, "must be in [5, 60]"),
    ("limits", "max_rate_radps"): (lambda v: 0.1 <= v <= 10.0, "must be in [0.1, 10]"),
    ("limits", "planning_margin_n"): (lambda v: 0.0 <= v <= 2.0, "must be in [0, 2]"),
    ("limits", "landing_speed_mps"): (lambda v: 0.2 <= v <= 10.0, "must be in [0.2, 10]"),
    ("limits", "hold_s"): (lambda v: v == 0.0 or 0.2 <= v <= 5.0, "must be 0 (off) or in [0.2, 5]"),
    ("limits", "hold_impact_mps"): (lambda v: 0.2 <= v <= 3.0, "must be in [0.2, 3]"),
    ("limits", "touchdown_impact_mps"): (
        lambda v: v == 0.0 or 0.1 <= v <= 2.0,
        "must be 0 (off) or in [0.1, 2]",
    ),
    ("limits", "touchdown_react_s"): (lambda v: 0.02 <= v <= 1.0, "must be in [0.02, 1]"),
    ("limits", "touchdown_brake_mps2"): (lambda v: 0.5 <= v <= 10.0, "must be in [0.5, 10]"),
    ("limits", "deck_clearance_m"): (
        lambda v: v == 0.0 or 0.02 <= v <= 1.0,
        "must be 0 (off) or in [0.02, 1]",
    ),
    ("timeouts", "max_replan_failures"): (lambda v: 1 <= v <= 100, "must be in 1..100"),
    ("mission", "go_around_attempts"): (lambda v: 0 <= v <= 10, "must be in 0..10"),
    ("mission", "terminal_violation_max"): (lambda v: v >= 0.0, "must be >= 0"),
    ("mission", "force_disarm_after_s"): (
        lambda v: v == 0.0 or 1.0 <= v <= 60.0,
        "must be 0 (never) or in [1, 60]",
    ),
    ("mission", "rehearsal_clearance_m"): (
        lambda v: v == 0.0 or 0.3 <= v <= 1.0,
        "must be 0 (off: a real touchdown) or in [0.3, 1.0]",
    ),
    ("mission", "rehearsal_hold_s"): (lambda v: 1.0 <= v <= 120.0, "must be in [1, 120]"),
    ("faults", "planner_fail_after"): (lambda v: v >= -1, "must be >= -1 (-1 = off)"),
}
_POSITIVE_SECTIONS = ("timeouts", "mission")  # every float there must be > 0 (unless ruled above)


def check_override(option: str, section: str, key: str, value: Any) -> None:
    """A command-line ``option`` that overrides ``section.key``: the config file's rule for that
    key, the InputError naming the option."""
    rule = _RULES.get((section, key))
    if rule is not None and not rule[0](value):
        raise InputError(f"{option} {value}: {rule[1]}")


def _check_value(section: str, key: str, value: Any, expected: type) -> Any:
    name = f"{section}.{key}" if section else key
    if expected is bool:
        if not isinstance(value, bool):
            raise InputError(f"{name} = {value!r}: must be true or false")
        return value
    if expected is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise InputError(f"{name} = {value!r}: must be an integer")
    elif expected is float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise InputError(f"{name} = {value!r}: must be a number")
        value = float(value)
        if not math.isfinite(value):
            raise InputError(f"{name} = {value!r}: must be finite")
    elif expected is str and not isinstance(value, str):
        raise InputError(f"{name} = {value!r}: must be a string")
    rule = _RULES.get((section, key))
    if rule is not None:
        pred, text = rule
        if not pred(value):
            raise InputError(f"{name} = {value!r}: {text}")
    elif section in _POSITIVE_SECTIONS and expected in (int, float) and not value > 0:
        raise InputError(f"{name} = {value!r}: must be > 0")
    return value


def _build(cls: Any, section: str, data: Any) -> Any:
    if not isinstance(data, dict):
        raise InputError(f"[{section}] must be a table, got {data!r}")
    known = {f.name: f for f in fields(cls)}
    for k in data:
        if k not in known:
            raise InputError(f"{section}.{k}: unknown key (known: {', '.join(sorted(known))})")
    kw = {}
    for k, v in data.items():
        kw[k] = _check_value(section, k, v, type(getattr(cls(), k)))
    return cls(**kw)


_SECTIONS: dict[str, Any] = {
    "vehicle": VehicleConfig,
    "carrier": CarrierConfig,
    "rates": RatesConfig,
    "limits": LimitsConfig,
    "timeouts": TimeoutsConfig,
    "mission": MissionConfig,
    "signing": SigningConfig,
    "faults": FaultsConfig,
}


def config_from_dict(data: dict[str, Any]) -> ServiceConfig:
    """Validate a parsed TOML document into a :class:`ServiceConfig` (InputError on any fault)."""
    kw: dict[str, Any] = {}
    for k, v in data.items():
        if k == "scenario":
            if not isinstance(v, str) or not v:
                raise InputError(f"scenario = {v!r}: must be a scenario name or TOML path")
            kw["scenario"] = v
        elif k in _SECTIONS:
            kw[k] = _build(_SECTIONS[k], k, v)
        else:
            raise InputError(f"{k}: unknown key (known: scenario, {', '.join(_SECTIONS)})")
    cfg = ServiceConfig(**kw)
    m = cfg.mission
    if m.rehearsal_clearance_m > 0.0 and m.rehearsal_clearance_m > m.terminal_height_m - 0.3:
        raise InputError(
            f"mission.rehearsal_clearance_m = {m.rehearsal_clearance_m}: must be at least 0.3 m below "
            f"mission.terminal_height_m ({m.terminal_height_m}): the rehearsal point is reached by "
            "the terminal descent"
        )
    if cfg.vehicle.system_id == cfg.carrier.system_id:
        raise InputError(f"carrier.system_id = {cfg.carrier.system_id}: must differ from vehicle.system_id")
    if cfg.vehicle.airframe:
        from planning.scenario import load_airframe

        try:
            load_airframe(cfg.vehicle.airframe)
        except InputError as exc:
            raise InputError(f"vehicle.airframe = {cfg.vehicle.airframe!r}: {exc}") from None
    return cfg


def flight_scenario(cfg: ServiceConfig) -> Any:
    """The scenario as this service flies it (a :class:`planning.scenario.Scenario`): the
    configured scenario, flown by ``vehicle.airframe`` when one is set."""
    from planning.scenario import load_airframe, load_scenario, with_airframe

    sc = load_scenario(cfg.scenario)
    return with_airframe(sc, load_airframe(cfg.vehicle.airframe)) if cfg.vehicle.airframe else sc


def load_config(path: str | Path | None) -> ServiceConfig:
    """Read ``path`` (TOML) or return the defaults when None."""
    if path is None:
        return ServiceConfig()
    p = Path(path)
    if not p.is_file():
        raise InputError(f"config file {p} does not exist")
    try:
        data = tomllib.loads(p.read_text(encoding="utf-8"))
    except tomllib.TOMLDecodeError as exc:
        raise InputError(f"config file {p}: not valid TOML: {exc}") from None
    except UnicodeDecodeError:
        raise InputError(f"config file {p}: not UTF-8 text") from None
    return config_from_dict(data)


def with_overrides(cfg: ServiceConfig, **changes: Any) -> ServiceConfig:
    """Copy with top-level fields replaced (e.g. ``vehicle=...``)."""
    from dataclasses import replace

    return replace(cfg, **changes)
