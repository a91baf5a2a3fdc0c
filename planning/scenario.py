"""Scenario: everything a landing plan needs, loaded from TOML and validated field by field.

A bad file raises :class:`planning.errors.InputError` whose message names the field, the value and
the rule, e.g. ``cone.angle_deg = 95: must be in (0, 90)``. Frame: z-up inertial, SI units.
Shipped scenarios (``paper-1`` .. ``paper-4``, the paper's Tables I-IV with NOTES.md's readings) live
in ``planning/scenarios/`` and are addressable by name.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any, Literal

import numpy as np

from planning.carrier import CarrierMotion, CircleCarrier, ConstantVelocityCarrier, StaticCarrier
from planning.errors import InputError
from planning.model import FloatArray, QuadrotorParams

Objective = Literal["paper_sum", "time_integral"]
TerminalAttitude = Literal["level", "free"]


@dataclass(frozen=True)
class NoFlyZone:
    """Ellipsoid ``||H (p - r(t))|| >= 1`` with ``H = diag(h_diag)`` (1/m).

    ``offset_m`` is the centre in the inertial frame, or relative to the carrier when
    ``moves_with_carrier`` (then ``r(t) = p_a(t) + offset``).
    """

    h_diag: tuple[float, float, float]
    offset_m: tuple[float, float, float]
    moves_with_carrier: bool

    def center_m(self, t_s: float, carrier: CarrierMotion) -> FloatArray:
        off = np.asarray(self.offset_m, dtype=float)
        return carrier.position_m(t_s) + off if self.moves_with_carrier else off

    def center_velocity_mps(self, t_s: float, carrier: CarrierMotion) -> FloatArray:
        return carrier.velocity_mps(t_s) if self.moves_with_carrier else np.zeros(3)


@dataclass(frozen=True)
class ScpSettings:
    """SCP weights, tolerances and limits (Table I; stopping rule eqs. 54-55)."""

    w_tr: float = 10.0
    w_vc: float = 1.0e4
    eps_tr: float = 1.0e-2
    eps_vc: float = 1.0e-4
    max_iterations: int = 50
    objective: Objective = "paper_sum"


@dataclass(frozen=True)
class Scenario:
    """A landing problem. Node indices are 1-based as in the paper (``l_node`` in 2..n_nodes-1)."""

    name: str
    params: QuadrotorParams
    start_state: FloatArray
    carrier: CarrierMotion
    pad_offset_m: FloatArray
    nfz: tuple[NoFlyZone, ...]
    cone_angle_deg: float
    safe_height_m: float
    terminal_attitude: TerminalAttitude
    lc_thrust_min_n: float
    lc_thrust_max_n: float
    lc_tilt_max_deg: float
    n_nodes: int
    l_node: int
    t_l_guess_s: float | None
    t_f_guess_s: float | None
    time_margin: float = 2.0
    max_speed_mps: float = 15.0
    # speed relative to the carrier on the landing-cone nodes (from node 3), m/s; None = unbounded
    # (the paper's problem)
    max_landing_speed_mps: float | None = None
    # attitude tilt bound of the 6-DoF plan from node 2 on, deg: ||(q_x, q_y)|| <= sin(tilt / 2).
    # None = the paper's Problem 2 (no attitude bound: only the 3-DoF thrust tilt is bounded). A
    # flying companion sets it below its setpoint limit, or its acceptance refuses the plan.
    max_attitude_tilt_deg: float | None = None
    # floor of the approach, m (z-up, the planning frame): the phase-1 nodes from node 3 on stay at
    # or above it (the landing cone keeps phase 2 above the pad). None = the paper's problem, which
    # knows no ground: around an NFZ on a carrier standing on the ground its plans dived 0.65 m
    # below it. A flying companion sets it at its plan floor (at most the pad's height).
    min_height_m: float | None = None
    scp: ScpSettings = field(default_factory=ScpSettings)
    description: str = ""

    def pad_position_m(self, t_s: float) -> FloatArray:
        return self.carrier.position_m(t_s) + self.pad_offset_m

    def pad_velocity_mps(self, t_s: float) -> FloatArray:
        return self.carrier.velocity_mps(t_s)

    def pad_acceleration_mps2(self, t_s: float) -> FloatArray:
        return self.carrier.acceleration_mps2(t_s)

    @property
    def moving_carrier(self) -> bool:
        return not isinstance(self.carrier, StaticCarrier)


# ----------------------------------------------------------------------------------------------
# loading and validation


class _Section:
    """A TOML table being read: every access names its dotted path; unknown keys are errors."""

    def __init__(self, data: Any, path: str) -> None:
        if not isinstance(data, dict):
            raise InputError(f"{path or 'scenario'}: must be a table")
        self.data = data
        self.path = path
        self.used: set[str] = set()

    def _name(self, key: str) -> str:
        return f"{self.path}.{key}" if self.path else key

    def has(self, key: str) -> bool:
        return key in self.data

    def sub(self, key: str, required: bool = True) -> _Section | None:
        self.used.add(key)
        if key not in self.data:
            if required:
                raise InputError(f"{self._name(key)}: missing table")
            return None
        return _Section(self.data[key], self._name(key))

    def number(
        self,
        key: str,
        default: float | None = None,
        *,
        lo: float | None = None,
        hi: float | None = None,
        lo_open: bool = False,
        hi_open: bool = False,
    ) -> float:
        self.used.add(key)
        name = self._name(key)
        if key not in self.data:
            if default is None:
                raise InputError(f"{name}: missing (a number is required)")
            return default
        v = self.data[key]
        if isinstance(v, bool) or not isinstance(v, int | float):
            raise InputError(f"{name} = {v!r}: must be a number")
        v = float(v)
        if not math.isfinite(v):
            raise InputError(f"{name} = {v}: must be finite")
        lo_bad = lo is not None and (v <= lo if lo_open else v < lo)
        hi_bad = hi is not None and (v >= hi if hi_open else v > hi)
        if lo_bad or hi_bad:
            left = "(" if lo_open else "["
            right = ")" if hi_open else "]"
            lo_s = "-inf" if lo is None else f"{lo:g}"
            hi_s = "inf" if hi is None else f"{hi:g}"
            raise InputError(f"{name} = {v:g}: must be in {left}{lo_s}, {hi_s}{right}")
        return v

    def optional_number(self, key: str, **kw: Any) -> float | None:
        if key not in self.data:
            self.used.add(key)
            return None
        return self.number(key, **kw)

    def integer(self, key: str, default: int | None = None, *, lo: int, hi: int) -> int:
        self.used.add(key)
        name = self._name(key)
        if key not in self.data:
            if default is None:
                raise InputError(f"{name}: missing (an integer is required)")
            return default
        v = self.data[key]
        if isinstance(v, bool) or not isinstance(v, int):
            raise InputError(f"{name} = {v!r}: must be an integer")
        if not lo <= v <= hi:
            raise InputError(f"{name} = {v}: must be in [{lo}, {hi}]")
        return int(v)

    def vector(self, key: str, n: int = 3, default: tuple[float, ...] | None = None) -> tuple[float, ...]:
        self.used.add(key)
        name = self._name(key)
        if key not in self.data:
            if default is None:
                raise InputError(f"{name}: missing (a list of {n} numbers is required)")
            return default
        v = self.data[key]
        ok = isinstance(v, list) and len(v) == n
        ok = ok and all(isinstance(e, int | float) and not isinstance(e, bool) for e in v)
        if not ok:
            raise InputError(f"{name} = {v!r}: must be a list of {n} numbers")
        out = tuple(float(e) for e in v)
        if not all(math.isfinite(e) for e in out):
            raise InputError(f"{name} = {v!r}: must be finite")
        return out

    def choice(self, key: str, options: tuple[str, ...], default: str | None = None) -> str:
        self.used.add(key)
        name = self._name(key)
        if key not in self.data:
            if default is None:
                raise InputError(f"{name}: missing (one of {', '.join(options)})")
            return default
        v = self.data[key]
        if v not in options:
            raise InputError(f"{name} = {v!r}: must be one of {', '.join(options)}")
        return str(v)

    def string(self, key: str, default: str) -> str:
        self.used.add(key)
        v = self.data.get(key, default)
        if not isinstance(v, str):
            raise InputError(f"{self._name(key)} = {v!r}: must be a string")
        return v

    def finish(self) -> None:
        extra = sorted(set(self.data) - self.used)
        if extra:
            raise InputError(f"{self._name(extra[0])}: unknown key")


def _params(s: _Section) -> QuadrotorParams:
    inertia = s.vector("inertia_kgm2")
    for i, v in enumerate(inertia):
        if v <= 0:
            raise InputError(f"{s.path}.inertia_kgm2[{i}] = {v:g}: must be > 0")
    p = QuadrotorParams(
        mass_kg=s.number("mass_kg", lo=0, lo_open=True),
        inertia_kgm2=(inertia[0], inertia[1], inertia[2]),
        arm_length_m=s.number("arm_length_m", lo=0, lo_open=True),
        torque_coeff_m=s.number("torque_coeff_m", lo=0, lo_open=True),
        rotor_thrust_min_n=s.number("rotor_thrust_min_n", lo=0),
        rotor_thrust_max_n=s.number("rotor_thrust_max_n", lo=0, lo_open=True),
        body_rate_max_radps=s.number("body_rate_max_radps", lo=0, lo_open=True),
        gravity_mps2=s.number("gravity_mps2", 9.81, lo=0, lo_open=True),
        drag_n_per_mps=s.number("drag_n_per_mps", 0.0, lo=0, hi=100),
    )
    s.finish()
    if p.rotor_thrust_min_n >= p.rotor_thrust_max_n:
        raise InputError(
            f"{s.path}.rotor_thrust_min_n = {p.rotor_thrust_min_n:g}: must be < rotor_thrust_max_n"
            f" = {p.rotor_thrust_max_n:g}"
        )
    if not p.rotor_thrust_min_n < p.hover_rotor_thrust_n < p.rotor_thrust_max_n:
        raise InputError(
            f"{s.path}.rotor_thrust_max_n = {p.rotor_thrust_max_n:g}: hover needs"
            f" {p.hover_rotor_thrust_n:.3g} N per rotor strictly inside [min, max] (bounds are per"
            " rotor, not collective)"
        )
    return p


def _carrier(s: _Section) -> tuple[CarrierMotion, FloatArray]:
    motion = s.choice("motion", ("static", "constant_velocity", "circle"))
    pad = np.asarray(s.vector("pad_offset_m", default=(0.0, 0.0, 0.0)), dtype=float)
    c: CarrierMotion
    if motion == "static":
        p = s.vector("position_m")
        c = StaticCarrier((p[0], p[1], p[2]))
    elif motion == "constant_velocity":
        p = s.vector("position_m")
        v = s.vector("velocity_mps")
        c = ConstantVelocityCarrier((p[0], p[1], p[2]), (v[0], v[1], v[2]))
    else:
        ctr = s.vector("center_m")
        radius = s.number("radius_m", lo=0, lo_open=True)
        speed = s.number("speed_mps", lo=0, lo_open=True, hi=30)
        direction = s.choice("direction", ("ccw", "cw"), "ccw")
        dsign = 1 if direction == "ccw" else -1
        if s.has("phase0_deg"):
            phase = math.radians(s.number("phase0_deg"))
        else:
            # phase from a point the carrier passes at a given time (how Table IV states it)
            at = s.vector("passes_through_m")
            t_at = s.number("passes_at_s", lo=0)
            ang = math.atan2(at[1] - ctr[1], at[0] - ctr[0])
            phase = ang - dsign * speed / radius * t_at
        c = CircleCarrier((ctr[0], ctr[1], ctr[2]), radius, speed, phase, dsign)
    s.finish()
    return c, pad


def _nfz(s: _Section) -> NoFlyZone:
    h = s.vector("h_diag_per_m", default=(1.0, 1.0, 1.0))
    for i, v in enumerate(h):
        if v <= 0:
            raise InputError(f"{s.path}.h_diag_per_m[{i}] = {v:g}: must be > 0")
    rel = s.choice("center", ("carrier", "fixed"), "carrier")
    off = s.vector("offset_m", default=(0.0, 0.0, 0.0))
    s.finish()
    return NoFlyZone((h[0], h[1], h[2]), (off[0], off[1], off[2]), rel == "carrier")


def scenario_from_dict(data: dict[str, Any], name: str = "scenario") -> Scenario:
    """Validate a parsed TOML document and build a :class:`Scenario`."""
    root = _Section(data, "")
    name = root.string("name", name)
    description = root.string("description", "")
    vs = root.sub("vehicle")
    assert vs is not None
    params = _params(vs)

    st = root.sub("start")
    assert st is not None
    q = np.asarray(st.vector("attitude_wxyz", 4, (1.0, 0.0, 0.0, 0.0)))
    if abs(float(np.linalg.norm(q)) - 1.0) > 1e-3:
        raise InputError(f"start.attitude_wxyz = {q.tolist()}: must be a unit quaternion")
    rate_deg = np.asarray(st.vector("body_rate_degps", default=(0.0, 0.0, 0.0)))
    x0 = np.concatenate(
        [
            st.vector("position_m"),
            st.vector("velocity_mps", default=(0.0, 0.0, 0.0)),
            q,
            np.radians(rate_deg),
        ]
    )
    st.finish()

    cs = root.sub("carrier")
    assert cs is not None
    carrier, pad = _carrier(cs)

    ls = root.sub("landing")
    assert ls is not None
    cone = ls.number("cone_angle_deg", lo=0, hi=90, lo_open=True, hi_open=True)
    hs = ls.number("safe_height_m", lo=0, lo_open=True, hi=100)
    term = ls.choice("terminal_attitude", ("level", "free"), "level")
    ls.finish()

    ts = root.sub("thrust_3dof")
    assert ts is not None
    umin = ts.number("min_n", lo=0)
    umax = ts.number("max_n", lo=0, lo_open=True)
    tilt = ts.number("tilt_max_deg", lo=0, hi=90, lo_open=True, hi_open=True)
    ts.finish()
    if umin >= umax:
        raise InputError(f"thrust_3dof.min_n = {umin:g}: must be < thrust_3dof.max_n = {umax:g}")
    weight = params.mass_kg * params.gravity_mps2
    if not umin < weight < umax:
        raise InputError(
            f"thrust_3dof.max_n = {umax:g}: the weight {weight:.3g} N must lie in (min_n, max_n)"
        )

    ns = root.sub("nodes")
    assert ns is not None
    n_nodes = ns.integer("N", lo=4, hi=200)
    l_node = ns.integer("l", lo=2, hi=n_nodes - 1)
    ns.finish()

    tsec = root.sub("time", required=False)
    t_l = t_f = None
    margin = 2.0
    if tsec is not None:
        t_l = tsec.optional_number("t_l_guess_s", lo=0, lo_open=True, hi=600)
        t_f = tsec.optional_number("t_f_guess_s", lo=0, lo_open=True, hi=600)
        margin = tsec.number("margin", 2.0, lo=1.0, hi=10.0)
        tsec.finish()
        if (t_l is None) != (t_f is None):
            raise InputError("time: give both t_l_guess_s and t_f_guess_s, or neither")
        if t_l is not None and t_f is not None and t_l >= t_f:
            raise InputError(f"time.t_l_guess_s = {t_l:g}: must be < time.t_f_guess_s = {t_f:g}")

    lim = root.sub("limits", required=False)
    vmax = 15.0
    vland: float | None = None
    att_tilt: float | None = None
    floor: float | None = None
    if lim is not None:
        vmax = lim.number("max_speed_mps", vmax, lo=0, lo_open=True, hi=100)
        if lim.has("max_landing_speed_mps"):
            vland = lim.number("max_landing_speed_mps", lo=0, lo_open=True, hi=100)
        if lim.has("max_attitude_tilt_deg"):
            att_tilt = lim.number("max_attitude_tilt_deg", lo=0, lo_open=True, hi=90, hi_open=True)
        if lim.has("min_height_m"):
            floor = lim.number("min_height_m", lo=-1e4, hi=1e4)
        lim.finish()

    sc = root.sub("scp", required=False)
    scp = ScpSettings()
    if sc is not None:
        scp = ScpSettings(
            w_tr=sc.number("w_tr", scp.w_tr, lo=0, lo_open=True),
            w_vc=sc.number("w_vc", scp.w_vc, lo=0, lo_open=True),
            eps_tr=sc.number("eps_tr", scp.eps_tr, lo=0, lo_open=True),
            eps_vc=sc.number("eps_vc", scp.eps_vc, lo=0, lo_open=True),
            max_iterations=sc.integer("max_iterations", scp.max_iterations, lo=1, hi=500),
            objective=sc.choice("objective", ("paper_sum", "time_integral"), scp.objective),  # type: ignore[arg-type]
        )
        sc.finish()

    zones: list[NoFlyZone] = []
    root.used.add("nfz")
    raw = data.get("nfz", [])
    if not isinstance(raw, list):
        raise InputError("nfz: must be an array of tables ([[nfz]])")
    for i, z in enumerate(raw):
        zones.append(_nfz(_Section(z, f"nfz[{i}]")))
    root.finish()

    return Scenario(
        name=name,
        params=params,
        start_state=x0,
        carrier=carrier,
        pad_offset_m=pad,
        nfz=tuple(zones),
        cone_angle_deg=cone,
        safe_height_m=hs,
        terminal_attitude=term,  # type: ignore[arg-type]
        lc_thrust_min_n=umin,
        lc_thrust_max_n=umax,
        lc_tilt_max_deg=tilt,
        n_nodes=n_nodes,
        l_node=l_node,
        t_l_guess_s=t_l,
        t_f_guess_s=t_f,
        time_margin=margin,
        max_speed_mps=vmax,
        max_landing_speed_mps=vland,
        max_attitude_tilt_deg=att_tilt,
        min_height_m=floor,
        scp=scp,
        description=description,
    )


def list_scenarios() -> list[str]:
    """Names of the shipped scenarios."""
    d = resources.files("planning") / "scenarios"
    return sorted(p.name[:-5] for p in d.iterdir() if p.name.endswith(".toml"))


def list_airframes() -> list[str]:
    """Names of the shipped airframes (vehicle descriptions, ``planning/airframes/``)."""
    d = resources.files("planning") / "airframes"
    return sorted(p.name[:-5] for p in d.iterdir() if p.name.endswith(".toml"))


def load_airframe(name_or_path: str | Path) -> QuadrotorParams:
    """A vehicle description: a shipped airframe by name (``px4-sih-quadx``) or a TOML file by
    path, whose ``[vehicle]`` table has the scenario's ``[vehicle]`` keys (checked the same way).
    Why apart from the scenario: the scenario is the landing problem, the airframe is what flies
    it; a service flies its one airframe in any scenario (``vehicle.airframe`` in its config)."""
    data, label = _read_toml("airframe", "airframes", list_airframes(), name_or_path)
    root = _Section(data, "")
    root.string("name", label)
    root.string("description", "")
    vs = root.sub("vehicle")
    assert vs is not None
    params = _params(vs)
    root.finish()
    return params


def with_airframe(scenario: Scenario, params: QuadrotorParams) -> Scenario:
    """``scenario`` flown by the vehicle ``params``: its 3-DoF thrust bounds kept within what four
    rotors of that vehicle can give (the scenario's own bounds were written for its vehicle)."""
    import dataclasses

    return dataclasses.replace(
        scenario,
        params=params,
        lc_thrust_min_n=max(
            min(scenario.lc_thrust_min_n, 4.0 * params.rotor_thrust_max_n), 4.0 * params.rotor_thrust_min_n
        ),
        lc_thrust_max_n=min(
            max(scenario.lc_thrust_max_n, 4.0 * params.rotor_thrust_min_n), 4.0 * params.rotor_thrust_max_n
        ),
    )


def load_scenario(name_or_path: str | Path) -> Scenario:
    """Load a shipped scenario by name (``paper-1``) or a TOML file by path."""
    data, label = _read_toml("scenario", "scenarios", list_scenarios(), name_or_path)
    return scenario_from_dict(data, label)


def _read_toml(
    kind: str, folder: str, shipped: list[str], name_or_path: str | Path
) -> tuple[dict[str, Any], str]:
    """A shipped ``planning/<folder>/<name>.toml`` or a file: (parsed TOML, its label)."""
    s = str(name_or_path)
    path = Path(s)
    if s in shipped:
        text = (resources.files("planning") / folder / f"{s}.toml").read_text()
        label = s
    elif path.is_file():
        text = path.read_text()
        label = path.stem
    else:
        raise InputError(f"{kind} {s!r}: no such file and not a shipped name ({', '.join(shipped)})")
    try:
        return tomllib.loads(text), label
    except tomllib.TOMLDecodeError as exc:
        raise InputError(f"{kind} {s!r}: malformed TOML: {exc}") from None
