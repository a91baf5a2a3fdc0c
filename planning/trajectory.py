"""Plan: a 6-DoF landing trajectory (node states, FOH rotor thrusts) with sampling and JSON I/O.

Frame: z-up inertial, body FLU, SI units, quaternion [w, x, y, z] body -> inertial.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np

from planning.model import NU, NX, FloatArray, QuadrotorParams, foh_rk4_chain_function

PlanStatus = Literal["converged", "max_iterations", "infeasible", "failed"]
PLAN_STATUSES: tuple[str, ...] = ("converged", "max_iterations", "infeasible", "failed")

_SUBSTEPS = 8  # RK4 steps per node interval used to build the dense sampling table
TABLE_SUBSTEPS = _SUBSTEPS

# compiled twins of ``foh_rk4_chain_function`` (planning.codegen registers them), by vehicle
_COMPILED_CHAIN: dict[tuple[QuadrotorParams, int], Any] = {}


# the chains mapped over a plan's intervals, by (vehicle, substeps, intervals, compiled twin or
# not): plans made in the control loop (terminal re-aims every 0.25 s) built the symbolic chain
# and its map anew each time, about 0.5 ms of a 5.6 ms re-aim here
_MAPPED_CHAIN: dict[tuple[QuadrotorParams, int, int, bool], Any] = {}


def use_compiled_chain(params: QuadrotorParams, fun: Any, substeps: int = _SUBSTEPS) -> None:
    """Build the sampling tables of plans for ``params`` with ``fun`` (a compiled twin of
    :func:`planning.model.foh_rk4_chain_function`, checked by the caller) in this process."""
    _COMPILED_CHAIN[(params, substeps)] = fun


def _mapped_chain(params: QuadrotorParams, intervals: int) -> Any:
    """The (compiled where registered) FOH RK4 chain of ``params`` mapped over ``intervals``."""
    base = _COMPILED_CHAIN.get((params, _SUBSTEPS))
    key = (params, _SUBSTEPS, intervals, base is not None)
    fun = _MAPPED_CHAIN.get(key)
    if fun is None:
        fun = (base if base is not None else foh_rk4_chain_function(params, _SUBSTEPS)).map(intervals)
        _MAPPED_CHAIN[key] = fun
    return fun


@dataclass(frozen=True)
class PlanSample:
    """State (13,) and rotor thrusts (4,) of a plan at one time."""

    t_s: float
    state: FloatArray
    rotor_thrust_n: FloatArray


@dataclass
class Plan:
    """A 6-DoF plan. ``t_s`` (N,) node times from 0; ``state`` (N, 13); ``rotor_thrust_n`` (N, 4).

    Controls are first-order hold between nodes (as in the SCP discretization). ``t0_s`` is the
    absolute time (s, any clock the caller uses) of node 1, so a replanned plan can be sampled on the
    same clock as the one it replaces. Node ``l`` (1-based) is at ``t_l_s``.
    """

    t_s: FloatArray
    state: FloatArray
    rotor_thrust_n: FloatArray
    t_l_s: float
    t_f_s: float
    status: PlanStatus
    params: QuadrotorParams
    t0_s: float = 0.0
    message: str = ""
    phase: str = "approach"  # "approach": two phases with the NFZ; "descent": already in the cone
    _dense_t: FloatArray | None = field(default=None, repr=False, compare=False)
    _dense_x: FloatArray | None = field(default=None, repr=False, compare=False)

    def __post_init__(self) -> None:
        self.t_s = np.asarray(self.t_s, dtype=float)
        self.state = np.asarray(self.state, dtype=float).reshape(-1, NX)
        self.rotor_thrust_n = np.asarray(self.rotor_thrust_n, dtype=float).reshape(-1, NU)
        n = self.t_s.shape[0]
        if self.state.shape[0] != n or self.rotor_thrust_n.shape[0] != n:
            raise ValueError("plan arrays must have one row per node")
        if n >= 2 and np.any(np.diff(self.t_s) <= 0):
            raise ValueError("plan node times must be strictly increasing")

    @property
    def usable(self) -> bool:
        """True when the plan may be flown (converged, or dynamically feasible at max iterations)."""
        return self.status in ("converged", "max_iterations") and bool(
            np.all(np.isfinite(self.state)) and np.all(np.isfinite(self.rotor_thrust_n))
        )

    def _build_dense(self) -> None:
        """Integrate the true dynamics from each node with the FOH thrusts (dense lookup table).

        Each interval restarts at its node state, so the table matches the plan at every node and
        follows the physics between nodes. All intervals are integrated in one mapped CasADi call.
        """
        n = len(self.t_s)
        if n < 2:
            dense_t, dense_x = np.asarray(self.t_s, dtype=float).copy(), self.state.copy()
        else:
            chain = _mapped_chain(self.params, n - 1)
            dt = np.diff(self.t_s) / _SUBSTEPS
            xs = chain(
                self.state[:-1].T, self.rotor_thrust_n[:-1].T, self.rotor_thrust_n[1:].T, dt[None, :]
            ).full()  # (13, (n-1) * substeps), interval-major
            ts = (self.t_s[:-1, None] + dt[:, None] * np.arange(_SUBSTEPS)[None, :]).reshape(-1)
            dense_t, dense_x = np.append(ts, self.t_s[-1]), np.vstack([xs.T, self.state[-1]])
        # both at once, the table last: a build that fails half-way leaves no half table behind
        # (one did, in a planner worker beside six busy processes: every later sample of that plan
        # failed an assertion, and so did the replans warm-started from it)
        self._dense_x = dense_x
        self._dense_t = dense_t

    def sample(self, t_s: float) -> PlanSample:
        """State and FOH rotor thrusts at plan-relative time ``t_s`` (clamped to [0, t_f])."""
        x, u = self.sample_many(np.array([t_s], dtype=float))
        t = float(np.clip(t_s, self.t_s[0], self.t_s[-1])) if math.isfinite(t_s) else 0.0
        return PlanSample(t_s=t, state=x[0], rotor_thrust_n=u[0])

    def sample_many(self, t_s: FloatArray) -> tuple[FloatArray, FloatArray]:
        """States (K, 13) and FOH rotor thrusts (K, 4) at plan-relative times ``t_s`` (K,), each
        clamped to [0, t_f] (a non-finite time reads as 0): :meth:`sample`, vectorized."""
        if self._dense_t is None or self._dense_x is None:
            self._build_dense()
        assert self._dense_t is not None and self._dense_x is not None
        tq = np.asarray(t_s, dtype=float).reshape(-1)
        t = np.where(np.isfinite(tq), np.clip(np.nan_to_num(tq), self.t_s[0], self.t_s[-1]), 0.0)
        u = np.column_stack([np.interp(t, self.t_s, self.rotor_thrust_n[:, i]) for i in range(NU)])
        if len(self._dense_t) < 2:
            return np.repeat(self._dense_x[:1], len(t), axis=0), u
        j = np.clip(np.searchsorted(self._dense_t, t, side="right") - 1, 0, len(self._dense_t) - 2)
        t0, t1 = self._dense_t[j], self._dense_t[j + 1]
        a = np.where(t1 <= t0, 0.0, (t - t0) / np.where(t1 <= t0, 1.0, t1 - t0))[:, None]
        x = (1 - a) * self._dense_x[j] + a * self._dense_x[j + 1]
        qn = np.linalg.norm(x[:, 6:10], axis=1, keepdims=True)
        x[:, 6:10] /= np.where(qn > 0, qn, 1.0)
        return x, u

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict (lists of floats)."""
        return {
            "status": self.status,
            "message": self.message,
            "t0_s": self.t0_s,
            "phase": self.phase,
            "t_l": self.t_l_s,
            "t_f": self.t_f_s,
            "t": self.t_s.tolist(),
            "state": self.state.tolist(),
            "rotor_thrust": self.rotor_thrust_n.tolist(),
            "params": {
                "mass_kg": self.params.mass_kg,
                "inertia_kgm2": list(self.params.inertia_kgm2),
                "arm_length_m": self.params.arm_length_m,
                "torque_coeff_m": self.params.torque_coeff_m,
                "rotor_thrust_min_n": self.params.rotor_thrust_min_n,
                "rotor_thrust_max_n": self.params.rotor_thrust_max_n,
                "body_rate_max_radps": self.params.body_rate_max_radps,
                "gravity_mps2": self.params.gravity_mps2,
            },
        }

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> Plan:
        """Inverse of :meth:`to_dict`."""
        pd = dict(d["params"])
        pd["inertia_kgm2"] = tuple(pd["inertia_kgm2"])
        status = d["status"]
        if status not in PLAN_STATUSES:
            raise ValueError(f"status = {status!r}: must be one of {PLAN_STATUSES}")
        return cls(
            t_s=np.asarray(d["t"], dtype=float),
            state=np.asarray(d["state"], dtype=float),
            rotor_thrust_n=np.asarray(d["rotor_thrust"], dtype=float),
            t_l_s=float(d["t_l"]),
            t_f_s=float(d["t_f"]),
            status=status,
            params=QuadrotorParams(**pd),
            t0_s=float(d.get("t0_s", 0.0)),
            message=str(d.get("message", "")),
            phase=str(d.get("phase", "approach")),
        )

    def save(self, path: str | Path) -> None:
        Path(path).write_text(json.dumps(self.to_dict(), indent=1))

    @classmethod
    def load(cls, path: str | Path) -> Plan:
        return cls.from_dict(json.loads(Path(path).read_text()))


def hover_plan(params: QuadrotorParams, position_m: FloatArray, duration_s: float = 2.0) -> Plan:
    """A plan that hovers at ``position_m`` (used as a safe fallback and in tests)."""
    n = 5
    t = np.linspace(0.0, duration_s, n)
    x = np.tile(params.hover_state(position_m), (n, 1))
    u = np.full((n, NU), params.hover_rotor_thrust_n)
    return Plan(t, x, u, t_l_s=duration_s / 2, t_f_s=duration_s, status="converged", params=params)
