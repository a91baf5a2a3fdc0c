"""The sampling space of a campaign (TOML, defaults shipped) and its space-filling sampler.

A space file overrides any key of ``default_space.toml`` (shipped with the package); an unknown key,
a wrong type or a value outside its rule raises :class:`planning.errors.InputError` naming the
dotted field, the value and the rule. A number is a fixed value, ``[lo, hi]`` a sampled range.

Sampling: one scrambled Sobol' sequence (``scipy.stats.qmc``) seeded by the campaign seed, one
dimension per parameter (categorical choices take a dimension of their own, split by weight), so
run ``i`` is the same whatever ``--runs`` is: a longer campaign extends a shorter one, and case
ids (``c00042``) are stable. A bound on the wind over the deck (``wind.max_airspeed_over_pad_mps``)
is a constraint across dimensions: points beyond it are skipped, in sequence order, so the kept
cases are still a prefix of one sequence (and still space-filling over what the bound leaves).
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from companion.campaign.spec import CaseSpec
from planning.errors import InputError

DEFAULT_SPACE = "default_space.toml"


@dataclass(frozen=True)
class Range:
    """A closed interval; ``lo == hi`` is a fixed value."""

    lo: float
    hi: float

    def at(self, u: float) -> float:
        """The point at fraction ``u`` in [0, 1)."""
        return self.lo if self.hi == self.lo else self.lo + u * (self.hi - self.lo)


# dotted key -> (lo, hi) that every value of it must lie in (inclusive)
_RULES: dict[str, tuple[float, float]] = {
    "run.max_time_s": (1.0, 120.0),
    "run.replan_hz": (0.5, 50.0),
    "run.control_hz": (20.0, 250.0),
    "start.horizontal_m": (0.0, 50.0),
    "start.bearing_deg": (-360.0, 720.0),
    "start.height_m": (-3.0, 20.0),
    "carrier.altitude_m": (0.5, 100.0),
    "carrier.heading_deg": (-360.0, 720.0),
    "carrier.straight_speed_mps": (0.0, 10.0),
    "carrier.circle_radius_m": (0.2, 50.0),
    "carrier.circle_speed_mps": (0.05, 10.0),
    "carrier.circle_ccw_fraction": (0.0, 1.0),
    "carrier.turn_speed_mps": (0.0, 10.0),
    "carrier.turn_angle_deg": (-180.0, 180.0),
    "carrier.turn_rate_degps": (1.0, 360.0),
    "carrier.turn_at_s": (0.0, 60.0),
    "wind.speed_mps": (0.0, 15.0),
    "wind.direction_deg": (-360.0, 720.0),
    "wind.gust_std_mps": (0.0, 5.0),
    "wind.gust_time_constant_s": (0.05, 60.0),
    "wind.max_airspeed_over_pad_mps": (0.1, 50.0),
    "vehicle.mass_error": (-0.4, 0.5),
    "vehicle.inertia_error": (-0.5, 1.0),
    "vehicle.hover_thrust_error": (-0.3, 0.3),
    "latency.command_ms": (0.0, 500.0),
    "latency.telemetry_ms": (0.0, 500.0),
    "link.dropout_probability": (0.0, 1.0),
    "link.dropout_s": (0.0, 5.0),
    "link.dropout_at_s": (0.0, 60.0),
    "compute.factor": (0.1, 20.0),
    "compute.replan_base_ms": (0.0, 1000.0),
    "compute.nmpc_base_ms": (0.0, 100.0),
}
_ESTIMATE_RULES: dict[str, tuple[float, float]] = {
    "pos_noise_m": (0.0, 5.0),
    "vel_noise_mps": (0.0, 5.0),
    "att_noise_rad": (0.0, 0.5),
    "rate_noise_radps": (0.0, 1.0),
    "pos_bias_std_m": (0.0, 5.0),
    "pos_bias_time_constant_s": (0.05, 600.0),
}
# fields that must be single numbers (not sampled)
_FIXED_ONLY = {
    "run.max_time_s",
    "run.replan_hz",
    "run.control_hz",
    "carrier.altitude_m",
    "carrier.circle_ccw_fraction",
    "wind.gust_time_constant_s",
    "wind.max_airspeed_over_pad_mps",
    "link.dropout_probability",
    "compute.replan_base_ms",
    "compute.nmpc_base_ms",
}
MOTIONS = ("static", "straight", "circle", "turn")
QUALITIES = ("mocap", "gps")


@dataclass(frozen=True)
class EstimatePreset:
    """Measurement errors of one estimate quality (std per axis; bias: Ornstein-Uhlenbeck)."""

    pos_noise_m: float
    vel_noise_mps: float
    att_noise_rad: float
    rate_noise_radps: float
    pos_bias_std_m: float
    pos_bias_time_constant_s: float


@dataclass(frozen=True)
class SamplingSpace:
    """A validated space: ranges (sampled), fixed numbers and categorical weights."""

    base_scenario: str
    ranges: dict[str, Range]  # dotted key -> range (lo == hi: fixed)
    motion_weights: dict[str, float]
    quality_weights: dict[str, float]
    estimates: dict[str, EstimatePreset]
    source: str  # where it came from (for the report)


def _default_dict() -> dict[str, Any]:
    text = (resources.files("companion.campaign") / DEFAULT_SPACE).read_text()
    return tomllib.loads(text)


def _merge(base: dict[str, Any], user: dict[str, Any], path: str) -> dict[str, Any]:
    out = dict(base)
    for key, v in user.items():
        name = f"{path}.{key}" if path else key
        if key not in base:
            raise InputError(f"{name}: unknown key")
        if isinstance(base[key], dict) and key not in ("motion_weights", "quality_weights"):
            if not isinstance(v, dict):
                raise InputError(f"{name}: must be a table")
            out[key] = _merge(base[key], v, name)
        else:
            out[key] = v
    return out


def _number(name: str, v: Any) -> float:
    if isinstance(v, bool) or not isinstance(v, int | float):
        raise InputError(f"{name} = {v!r}: must be a number or a [lo, hi] range")
    f = float(v)
    if not math.isfinite(f):
        raise InputError(f"{name} = {v}: must be finite")
    return f


def _range(name: str, v: Any, rule: tuple[float, float]) -> Range:
    lo_ok, hi_ok = rule
    if isinstance(v, list):
        if name in _FIXED_ONLY:
            raise InputError(f"{name} = {v!r}: must be a single number (it is not sampled)")
        if len(v) != 2:
            raise InputError(f"{name} = {v!r}: a range must be [lo, hi]")
        lo, hi = _number(name, v[0]), _number(name, v[1])
        if lo > hi:
            raise InputError(f"{name} = {v!r}: lo must be <= hi")
    else:
        lo = hi = _number(name, v)
    for x in (lo, hi):
        if not lo_ok <= x <= hi_ok:
            raise InputError(f"{name} = {v!r}: must lie in [{lo_ok:g}, {hi_ok:g}]")
    return Range(lo, hi)


def _weights(name: str, v: Any, options: tuple[str, ...]) -> dict[str, float]:
    if not isinstance(v, dict):
        raise InputError(f"{name} = {v!r}: must be a table of weights, e.g. {{ {options[0]} = 1.0 }}")
    out: dict[str, float] = {}
    for k, w in v.items():
        if k not in options:
            raise InputError(f"{name}.{k}: unknown (one of {', '.join(options)})")
        f = _number(f"{name}.{k}", w)
        if f < 0:
            raise InputError(f"{name}.{k} = {w!r}: must be >= 0")
        out[k] = f
    if sum(out.values()) <= 0:
        raise InputError(f"{name} = {v!r}: at least one weight must be > 0")
    return {k: out.get(k, 0.0) for k in options}


def space_from_dict(user: dict[str, Any], source: str = "user") -> SamplingSpace:
    """Validate ``user`` (a parsed space TOML) over the shipped defaults."""
    data = _merge(_default_dict(), user, "")
    ranges: dict[str, Range] = {}
    for key, rule in _RULES.items():
        table, field = key.split(".")
        ranges[key] = _range(key, data[table][field], rule)
    base = data["run"]["base_scenario"]
    if not isinstance(base, str):
        raise InputError(f"run.base_scenario = {base!r}: must be a scenario name or a path")
    from planning.scenario import load_scenario

    try:
        load_scenario(base)
    except InputError as exc:
        raise InputError(f"run.base_scenario = {base!r}: {exc}") from None
    estimates: dict[str, EstimatePreset] = {}
    for q in QUALITIES:
        tab = data["estimate"][q]
        vals = {}
        for k, rule in _ESTIMATE_RULES.items():
            name = f"estimate.{q}.{k}"
            r = _range(name, tab[k], rule)
            if r.lo != r.hi:
                raise InputError(f"{name} = {tab[k]!r}: must be a single number (a preset is not sampled)")
            vals[k] = r.lo
        estimates[q] = EstimatePreset(**vals)
    return SamplingSpace(
        base_scenario=base,
        ranges=ranges,
        motion_weights=_weights("carrier.motion_weights", data["carrier"]["motion_weights"], MOTIONS),
        quality_weights=_weights("estimate.quality_weights", data["estimate"]["quality_weights"], QUALITIES),
        estimates=estimates,
        source=source,
    )


SHIPPED = {"default": DEFAULT_SPACE, "envelope": "envelope_space.toml"}


def load_space(path: Path | None) -> SamplingSpace:
    """The shipped default space (``path`` None), a shipped one by name (``default``,
    ``envelope``: the documented envelope only) or a user's file over the default."""
    if path is None:
        return space_from_dict({}, source=f"default ({DEFAULT_SPACE})")
    if str(path) in SHIPPED and not path.exists():
        text = (resources.files("companion.campaign") / SHIPPED[str(path)]).read_text()
        return space_from_dict(tomllib.loads(text), source=f"{path} ({SHIPPED[str(path)]})")
    try:
        text = path.read_text()
    except OSError as exc:
        raise InputError(f"--space {path}: cannot read: {exc.strerror}") from None
    try:
        user = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise InputError(f"--space {path}: malformed TOML: {exc}") from None
    return space_from_dict(user, source=str(path))


# one Sobol' dimension each, in this order (append only: the order fixes the cases)
_DIMS = (
    "start.horizontal_m",
    "start.bearing_deg",
    "start.height_m",
    "carrier.motion",
    "carrier.heading_deg",
    "carrier.straight_speed_mps",
    "carrier.circle_radius_m",
    "carrier.circle_speed_mps",
    "carrier.circle_direction",
    "carrier.turn_speed_mps",
    "carrier.turn_angle_deg",
    "carrier.turn_rate_degps",
    "carrier.turn_at_s",
    "wind.speed_mps",
    "wind.direction_deg",
    "wind.gust_std_mps",
    "vehicle.mass_error",
    "vehicle.inertia_error_x",
    "vehicle.inertia_error_y",
    "vehicle.inertia_error_z",
    "vehicle.hover_thrust_error",
    "latency.command_ms",
    "latency.telemetry_ms",
    "estimate.quality",
    "link.dropout",
    "link.dropout_s",
    "link.dropout_at_s",
    "compute.factor",
)


def _pick(u: float, weights: dict[str, float]) -> str:
    total = sum(weights.values())
    acc = 0.0
    last = ""
    for k, w in weights.items():
        if w <= 0:
            continue
        acc += w / total
        last = k
        if u < acc:
            return k
    return last


def run_seed(campaign_seed: int, index: int) -> int:
    """The RNG seed of run ``index`` (independent streams per run, stable across ``--runs``)."""
    return int(np.random.SeedSequence([campaign_seed, index]).generate_state(1)[0])


def sample_cases(space: SamplingSpace, runs: int, seed: int, profile: str = "px4-sih") -> list[CaseSpec]:
    """``runs`` cases, space-filling: the first ``runs`` points of a scrambled Sobol' sequence that
    lie within the wind-over-the-deck bound (all of them when there is none)."""
    from scipy.stats import qmc

    if runs < 1:
        raise InputError(f"--runs = {runs}: must be >= 1")
    if profile not in ("px4-sih", "ideal"):
        raise InputError(f"--profile = {profile!r}: must be px4-sih or ideal")
    bound = space.ranges["wind.max_airspeed_over_pad_mps"].lo
    n2 = 1 << max(0, (runs - 1).bit_length())  # draw a power of two (Sobol' balance), keep a prefix
    most = n2 * _MAX_DRAW_FACTOR
    out: list[CaseSpec] = []
    done = 0  # points already judged: a longer draw of the same sequence starts with them
    while True:
        u = qmc.Sobol(d=len(_DIMS), scramble=True, seed=seed).random(n2)
        cases = (_case(space, i, u[i], seed, profile) for i in range(done, n2))
        out += [c for c in cases if c.airspeed_over_pad_mps <= bound]
        done = n2
        if len(out) >= runs:
            break
        if n2 >= most:
            raise InputError(
                f"wind.max_airspeed_over_pad_mps = {bound:g}: only {len(out)} of {n2} sampled cases"
                f" lie within it (--runs = {runs}); widen the bound or narrow the carrier and wind ranges"
            )
        n2 *= 2
    # case ids and seeds stay those of the Sobol' point: under a bound the ids have gaps
    return out[:runs]


# a bound that keeps fewer than 1 in 16 sampled points is an error, not a long wait
_MAX_DRAW_FACTOR = 16


def _case(space: SamplingSpace, i: int, point: Any, seed: int, profile: str) -> CaseSpec:
    """The case of Sobol' point ``point``, number ``i`` of the sequence."""
    r = space.ranges
    x = dict(zip(_DIMS, (float(v) for v in point), strict=True))
    motion = _pick(x["carrier.motion"], space.motion_weights)
    speed = {
        "static": 0.0,
        "straight": r["carrier.straight_speed_mps"].at(x["carrier.straight_speed_mps"]),
        "circle": r["carrier.circle_speed_mps"].at(x["carrier.circle_speed_mps"]),
        "turn": r["carrier.turn_speed_mps"].at(x["carrier.turn_speed_mps"]),
    }[motion]
    quality = _pick(x["estimate.quality"], space.quality_weights)
    est = space.estimates[quality]
    dropout = x["link.dropout"] < r["link.dropout_probability"].lo
    return CaseSpec(
        case_id=f"c{i:05d}",
        index=i,
        campaign_seed=seed,
        seed=run_seed(seed, i),
        profile=profile,
        base_scenario=space.base_scenario,
        max_time_s=r["run.max_time_s"].lo,
        replan_hz=r["run.replan_hz"].lo,
        control_hz=r["run.control_hz"].lo,
        start_horizontal_m=r["start.horizontal_m"].at(x["start.horizontal_m"]),
        start_bearing_deg=r["start.bearing_deg"].at(x["start.bearing_deg"]),
        start_height_m=r["start.height_m"].at(x["start.height_m"]),
        carrier_motion=motion,  # type: ignore[arg-type]
        carrier_altitude_m=r["carrier.altitude_m"].lo,
        carrier_heading_deg=r["carrier.heading_deg"].at(x["carrier.heading_deg"]),
        carrier_speed_mps=speed,
        circle_radius_m=r["carrier.circle_radius_m"].at(x["carrier.circle_radius_m"]),
        circle_ccw=x["carrier.circle_direction"] < r["carrier.circle_ccw_fraction"].lo,
        turn_angle_deg=r["carrier.turn_angle_deg"].at(x["carrier.turn_angle_deg"]),
        turn_rate_degps=r["carrier.turn_rate_degps"].at(x["carrier.turn_rate_degps"]),
        turn_at_s=r["carrier.turn_at_s"].at(x["carrier.turn_at_s"]),
        wind_speed_mps=r["wind.speed_mps"].at(x["wind.speed_mps"]),
        wind_direction_deg=r["wind.direction_deg"].at(x["wind.direction_deg"]),
        gust_std_mps=r["wind.gust_std_mps"].at(x["wind.gust_std_mps"]),
        gust_time_constant_s=r["wind.gust_time_constant_s"].lo,
        mass_error=r["vehicle.mass_error"].at(x["vehicle.mass_error"]),
        inertia_error_x=r["vehicle.inertia_error"].at(x["vehicle.inertia_error_x"]),
        inertia_error_y=r["vehicle.inertia_error"].at(x["vehicle.inertia_error_y"]),
        inertia_error_z=r["vehicle.inertia_error"].at(x["vehicle.inertia_error_z"]),
        hover_thrust_error=r["vehicle.hover_thrust_error"].at(x["vehicle.hover_thrust_error"]),
        command_latency_ms=r["latency.command_ms"].at(x["latency.command_ms"]),
        telemetry_latency_ms=r["latency.telemetry_ms"].at(x["latency.telemetry_ms"]),
        estimate=quality,
        pos_noise_m=est.pos_noise_m,
        vel_noise_mps=est.vel_noise_mps,
        att_noise_rad=est.att_noise_rad,
        rate_noise_radps=est.rate_noise_radps,
        pos_bias_std_m=est.pos_bias_std_m,
        pos_bias_time_constant_s=est.pos_bias_time_constant_s,
        dropout_at_s=r["link.dropout_at_s"].at(x["link.dropout_at_s"]) if dropout else 0.0,
        dropout_s=r["link.dropout_s"].at(x["link.dropout_s"]) if dropout else 0.0,
        compute_factor=r["compute.factor"].at(x["compute.factor"]),
        replan_base_ms=r["compute.replan_base_ms"].lo,
        nmpc_base_ms=r["compute.nmpc_base_ms"].lo,
    )
