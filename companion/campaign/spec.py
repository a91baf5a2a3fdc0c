"""What one campaign run is (:class:`CaseSpec`) and what came of it (:class:`RunOutcome`).

Both are frozen, flat dataclasses of numbers and strings so that they travel to Dask workers,
become one parquet row each, and round-trip through a case file (``DIR/cases/<id>.toml``) that
``avc-lander sim --case FILE`` replays. Frames: z-up ENU, SI units unless a name says otherwise.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

from planning.errors import InputError

CarrierKind = Literal["static", "straight", "circle", "turn"]
Outcome = Literal["landed", "holding", "aborted", "crashed", "error"]
OUTCOMES: tuple[str, ...] = ("landed", "holding", "aborted", "crashed", "error")


@dataclass(frozen=True)
class CaseSpec:
    """Every sampled parameter of one run, and its seed: the run is a function of this alone."""

    case_id: str  # "c00042": stable for a (space, seed, index)
    index: int  # position in the campaign's Sobol' sequence
    campaign_seed: int
    seed: int  # the run's RNG seed (sensor noise, gusts, bias), derived from (campaign_seed, index)
    profile: str  # the mock's profile: "px4-sih" (PX4 SIH quadx, PX4 loops) | "ideal" (the v0.1 mock)
    base_scenario: str
    max_time_s: float
    replan_hz: float
    control_hz: float
    # start, relative to the pad at t = 0 (bearing from the carrier's heading, counter-clockwise)
    start_horizontal_m: float
    start_bearing_deg: float
    start_height_m: float
    # carrier
    carrier_motion: CarrierKind
    carrier_altitude_m: float
    carrier_heading_deg: float
    carrier_speed_mps: float  # straight / circle / turn speed (0 for static)
    circle_radius_m: float
    circle_ccw: bool
    turn_angle_deg: float
    turn_rate_degps: float
    turn_at_s: float
    # wind (blowing towards wind_direction_deg)
    wind_speed_mps: float
    wind_direction_deg: float
    gust_std_mps: float
    gust_time_constant_s: float
    # true vehicle vs nominal model
    mass_error: float
    inertia_error_x: float
    inertia_error_y: float
    inertia_error_z: float
    hover_thrust_error: float
    # latencies
    command_latency_ms: float
    telemetry_latency_ms: float
    # estimate quality (preset name and its values, so a case file replays without the space)
    estimate: str
    pos_noise_m: float
    vel_noise_mps: float
    att_noise_rad: float
    rate_noise_radps: float
    pos_bias_std_m: float
    pos_bias_time_constant_s: float
    # one link dropout (0 s: none)
    dropout_at_s: float
    dropout_s: float
    # compute
    compute_factor: float
    replan_base_ms: float
    nmpc_base_ms: float

    @property
    def spec_hash(self) -> str:
        """Hash of every field: a resumed campaign checks that a stored run is this very case."""
        text = json.dumps(dataclasses.asdict(self), sort_keys=True)
        return hashlib.sha256(text.encode()).hexdigest()[:16]

    @property
    def carrier_speed_nominal_mps(self) -> float:
        return 0.0 if self.carrier_motion == "static" else self.carrier_speed_mps

    @property
    def airspeed_over_pad_mps(self) -> float:
        """The most airspeed (m/s) the vehicle has while it keeps station over the pad: |carrier
        velocity - mean wind| at its worst over the carrier's motion (a circle meets every heading;
        a turn both headings): the wind over the deck, as ship-landing envelopes state it. Why it
        bounds the envelope: with SIH's drag (1 N per m/s on 1 kg) holding over the pad takes
        atan(airspeed / g) of tilt, 17 deg at 3 m/s; the gate lets no descent through that needs
        more (``ALIGN_TILT_DEG``) and the mock's legs tip over at 20 deg."""
        v = self.carrier_speed_nominal_mps
        w = self.wind_speed_mps
        if self.carrier_motion == "circle":
            return v + w
        headings = [self.carrier_heading_deg]
        if self.carrier_motion == "turn":
            headings.append(self.carrier_heading_deg + self.turn_angle_deg)
        wa = math.radians(self.wind_direction_deg)
        out = 0.0
        for h in headings:
            a = math.radians(h)
            out = max(out, math.hypot(v * math.cos(a) - w * math.cos(wa), v * math.sin(a) - w * math.sin(wa)))
        return out

    def to_toml(self, comment: str = "") -> str:
        """The case file: a ``[case]`` table with every field (``avc-lander sim --case FILE``)."""
        lines = [f"# {c}" for c in comment.splitlines()] if comment else []
        lines.append("[case]")
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if isinstance(v, bool):
                s = "true" if v else "false"
            elif isinstance(v, int):
                s = str(v)
            elif isinstance(v, float):
                s = repr(v)  # shortest round-tripping form: the replay is bit-exact
            else:
                s = json.dumps(v)
            lines.append(f"{f.name} = {s}")
        return "\n".join(lines) + "\n"


def case_from_dict(data: dict[str, Any], where: str = "case") -> CaseSpec:
    """Build a :class:`CaseSpec` from a ``[case]`` table, each field checked for its type."""
    kw: dict[str, Any] = {}
    names = {f.name for f in dataclasses.fields(CaseSpec)}
    for key in data:
        if key not in names:
            raise InputError(f"{where}.{key}: unknown key")
    for f in dataclasses.fields(CaseSpec):
        if f.name not in data:
            raise InputError(f"{where}.{f.name}: missing")
        v = data[f.name]
        ok: bool
        if f.type in ("bool",):
            ok = isinstance(v, bool)
        elif f.type in ("int",):
            ok = isinstance(v, int) and not isinstance(v, bool)
        elif f.type in ("float",):
            ok = isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(float(v))
            v = float(v) if ok else v
        else:
            ok = isinstance(v, str)
        if not ok:
            raise InputError(f"{where}.{f.name} = {v!r}: must be a {f.type}")
        kw[f.name] = v
    if kw["carrier_motion"] not in ("static", "straight", "circle", "turn"):
        raise InputError(
            f"{where}.carrier_motion = {kw['carrier_motion']!r}: must be one of"
            " static, straight, circle, turn"
        )
    if kw["profile"] not in ("px4-sih", "ideal"):
        raise InputError(f"{where}.profile = {kw['profile']!r}: must be px4-sih or ideal")
    return CaseSpec(**kw)


def load_case(path: Path) -> CaseSpec:
    """Read a case file written by the campaign (``DIR/cases/<id>.toml``)."""
    try:
        data = tomllib.loads(path.read_text())
    except OSError as exc:
        raise InputError(f"--case {path}: cannot read: {exc.strerror}") from None
    except tomllib.TOMLDecodeError as exc:
        raise InputError(f"--case {path}: malformed TOML: {exc}") from None
    if not isinstance(data.get("case"), dict):
        raise InputError(f"--case {path}: no [case] table")
    return case_from_dict(data["case"], "case")


@dataclass(frozen=True)
class RunOutcome:
    """What one closed-loop landing gave. Distances m, speeds m/s, times s unless named ms.

    ``outcome``: landed (touchdown on the pad within the contact model's limits), crashed (any
    other contact, the ground, a non-finite state), holding (neither by ``max_time_s``: the
    vehicle is still flying), aborted (no usable first plan), error (an exception: ``traceback``).
    ``cause`` is a short key for anything but a landing ("touchdown_too_fast", "timeout", ...).
    ``unsupported`` names the case's parameters the simulation could not express (never silently
    ignored). ``touchdown_dx_m`` / ``_dy_m``: where the lander touched, relative to the pad
    centre, ENU axes.
    """

    case_id: str
    spec_hash: str
    outcome: Outcome
    cause: str
    detail: str
    touchdown_error_m: float = math.nan
    touchdown_dx_m: float = math.nan
    touchdown_dy_m: float = math.nan
    relative_speed_mps: float = math.nan
    tracking_rmse_m: float = math.nan
    max_tilt_deg: float = math.nan
    t_end_s: float = math.nan
    failsafes: tuple[str, ...] = ()
    nmpc_fallbacks: int = 0
    replans: int = 0
    replans_failed: int = 0
    nmpc_ms_p50: float = math.nan
    nmpc_ms_p99: float = math.nan
    replan_ms_p50: float = math.nan
    replan_ms_p99: float = math.nan
    replan_delay_ms: float = math.nan  # modelled: compute_factor * replan_base_ms
    setup_s: float = math.nan  # planner build + warm-up on this worker (0 when cached)
    wall_s: float = math.nan
    unsupported: tuple[str, ...] = ()
    traceback: str = ""
    worker: str = ""
    events: tuple[str, ...] = field(default=(), repr=False)

    @property
    def success(self) -> bool:
        return self.outcome == "landed"
