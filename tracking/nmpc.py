"""Nominal NMPC tracker: tracks a :class:`planning.trajectory.Plan`, outputs PX4 attitude setpoints.

Model (``NmpcConfig.model``):

- ``"rate"``: the shared 6-DoF model (:func:`planning.model.dynamics_function`) with the
  body rates taken as inputs instead of states, i.e. state ``[p, v, q]`` (10,), input
  ``[T_collective (N), omega_x, omega_y, omega_z (rad/s, FLU)]``. This is the model of a vehicle
  whose attitude/rate loop is closed by PX4 (the setpoints go to PX4's attitude controller): we
  command attitude, rates and thrust, PX4 makes the torques. Equal rotor split (zero torque) is used
  to call the shared function, so the translational and attitude kinematics are the shared ones.
- ``"rate_lag"`` (default): as ``"rate"`` plus PX4's rate loop as a first-order lag
  (``rate_time_constant_s``) from the commanded to the actual body rate; state
  ``[p, v, q, omega]`` (13,). The reduced model "that includes PX4's attitude loop": measured in
  the closed loop it tracks best (paper-1 with replanning, seeds 0-2: RMSE 2.1-2.6 cm, max tilt
  21 deg, vs 14-56 cm and one crash for ``"rate"``).
- ``"full"``: the shared 13-state model with the four rotor thrusts as inputs (as the planner uses).
  The setpoint is then the predicted attitude/rates and the summed rotor thrust.

All are timed by ``bench/bench_nmpc.py``; see the README for the closed-loop comparison.

Solver: real-time iteration (one Gauss-Newton SQP step per tick, multiple shooting, RK4), the QP
solved by a CasADi conic plugin (``NmpcConfig.qp_solver``), warm started from the previous solution
shifted in time. Every setpoint passes :func:`validate_setpoint` before it leaves: finite, unit
quaternion, tilt and thrust within bounds. On QP failure it falls back to the plan's feed-forward.

Frames: inertial z-up (ENU), body FLU, quaternion ``[w, x, y, z]`` body -> inertial, SI units.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np

from planning.geometry import yaw_from_quat
from planning.model import FloatArray, QuadrotorParams, quat_from_z_axis
from planning.trajectory import Plan

ModelKind = Literal["rate", "rate_lag", "full"]
SetpointStatus = Literal["ok", "fallback"]


@dataclass(frozen=True)
class NmpcConfig:
    """NMPC settings. Weights are on residuals squared (SI units); ``*_terminal`` scales node N."""

    horizon_s: float = 1.0
    n_intervals: int = 20
    model: ModelKind = "rate_lag"
    qp_solver: str = "hpipm"
    # HPIPM's "speed_abs" (its absolute IPM formulation): 11 % faster at p50, 17 % at p99 than
    # "speed" on 1,433 QPs recorded in a paper-4 flight in 2 m/s of wind, interleaved
    # (bench/bench_nmpc_qp_modes.py), the steps within 2.4e-3; the sim on paper-1..4 (wind 2, 2
    # seeds) landed 8/8 with either, RMSE within 0.4 cm; genuine PX4 (static, rehearsal; 3 pairs
    # each) read alike (measured 2026-12-25). A QP it leaves infeasible is caught by qp_feas_tol.
    qp_options: tuple[tuple[str, Any], ...] = (("hpipm", {"mode": "speed_abs"}),)
    weight_pos: tuple[float, float, float] = (300.0, 300.0, 500.0)
    weight_vel: tuple[float, float, float] = (40.0, 40.0, 80.0)
    weight_quat: float = 20.0
    weight_rate: float = 5.0
    weight_thrust: float = 0.2
    weight_rotor: float = 0.2
    weight_du: float = 2.0  # penalty on the first input's change from the last applied input
    terminal_scale: float = 3.0
    max_tilt_deg: float = 35.0
    max_rate_radps: float = 3.0
    # collective thrust kept this far inside 4*[T_min, T_max] (rate model): PX4's mixer (airmode
    # off) needs rotor headroom to make attitude torques; at 4*T_min the vehicle cannot steer
    thrust_margin_n: float = 1.0
    # attitude setpoint = predicted attitude this far ahead of the (latency-compensated) state; 0
    # because PX4 adds P * (q_sp - q) to the rate feed-forward: a lead here doubles the rate
    attitude_lookahead_s: float = 0.0
    # thrust setpoint = planned thrust this far ahead: the rotors lag the command (first order,
    # ~30 ms), so the command leads by that much (measured: lower touchdown speed)
    thrust_lead_s: float = 0.03
    # reference blends from the old to the new plan over this time (measured on paper-1..4 with
    # replanning, 2 seeds, mild and 2 m/s wind: 0.25 s landed 14/16, 0.6 s 16/16)
    plan_blend_s: float = 0.6
    ref_table_dt_s: float = 0.01
    qp_feas_tol: float = 1e-3  # max primal violation of the QP solution accepted
    # past the plan's end the reference keeps the final velocity plus this descent (m/s) relative
    # to it, so the feet are pressed onto the pad (as PX4's land mode does) instead of hovering
    post_plan_descent_mps: float = 0.0
    # ... for at most this long (s), then the reference holds that point at rest: a plan that ended
    # with no successor (replans late or refused) must not lead the vehicle on for ever (genuine
    # PX4, rehearsal on a circling carrier, a 3x slower computer: the reference ran on along the
    # carrier's tangent and 0.2 m/s down for 60 s, the lander 28 m away and onto the ground)
    post_plan_max_s: float = 2.0
    rate_time_constant_s: float = 0.07  # model "rate_lag": commanded -> actual body rate lag
    # bound on the external-acceleration estimate used by the model (per axis). Wind w adds k w / m
    # of drag the model (still air) lacks: on SIH's 1 N/(m/s) on 1 kg, 1 m/s^2 per m/s of wind. At
    # 2.0 the estimate was clipped in winds above 2 m/s and the vehicle hovered 0.18-0.20 m off the
    # pad centre at the alignment gate until the run timed out (campaign, envelope, wind 2.1-3 m/s:
    # 9 of its 22 holds land at 4.0); 4.0 covers the envelope's 3 m/s plus gusts
    max_bias_mps2: float = 4.0


@dataclass(frozen=True)
class AttitudeSetpoint:
    """What goes to PX4 (SET_ATTITUDE_TARGET), in ENU/FLU and newtons.

    ``status`` is ``"fallback"`` when the plan's feed-forward was used instead of the NMPC solution;
    ``events`` names what happened (``qp_failed``, ``nonfinite_solution``, ``clamped_tilt`` ...).
    """

    t_s: float
    q_enu_flu_wxyz: FloatArray
    thrust_n: float
    body_rate_flu_radps: FloatArray
    status: SetpointStatus
    events: tuple[str, ...]
    solve_ms: float


@dataclass(frozen=True)
class SetpointLimits:
    """Bounds every outgoing setpoint must satisfy."""

    max_tilt_rad: float
    thrust_min_n: float
    thrust_max_n: float
    max_rate_radps: float

    @staticmethod
    def from_params(params: QuadrotorParams, max_tilt_deg: float, max_rate_radps: float) -> SetpointLimits:
        return SetpointLimits(
            max_tilt_rad=math.radians(max_tilt_deg),
            thrust_min_n=4.0 * params.rotor_thrust_min_n,
            thrust_max_n=4.0 * params.rotor_thrust_max_n,
            max_rate_radps=max_rate_radps,
        )


def _clip(a: Any, lo: Any, hi: Any) -> Any:
    """np.clip without its per-call overhead (small arrays, called every tick)."""
    return np.minimum(np.maximum(a, lo), hi)


def _finite(a: FloatArray) -> bool:
    return bool(np.all(np.isfinite(a)))


def validate_setpoint(
    t_s: float,
    q_wxyz: FloatArray,
    thrust_n: float,
    rate_radps: FloatArray,
    limits: SetpointLimits,
    *,
    fallback_thrust_n: float,
    status: SetpointStatus = "ok",
    events: tuple[str, ...] = (),
    solve_ms: float = 0.0,
) -> AttitudeSetpoint:
    """The last gate: returns a setpoint that is finite, unit, within tilt/thrust/rate bounds.

    Non-finite quaternion -> level (zero yaw); over-tilted -> tilt reduced to the limit about the
    same axis (heading kept); non-finite thrust -> ``fallback_thrust_n``; thrust and rates clipped.
    Every correction is recorded in ``events``.
    """
    ev = list(events)
    q = np.asarray(q_wxyz, dtype=float).reshape(-1)
    if q.shape != (4,) or not _finite(q) or float(np.linalg.norm(q)) < 1e-6:
        q = np.array([1.0, 0.0, 0.0, 0.0])
        ev.append("nonfinite_attitude")
    q = q / float(np.linalg.norm(q))
    if q[0] < 0:
        q = -q
    # tilt: cos(tilt) = 1 - 2 (qx^2 + qy^2)
    s2 = float(q[1] ** 2 + q[2] ** 2)
    s2_max = math.sin(limits.max_tilt_rad / 2.0) ** 2
    if s2 > s2_max:
        # rebuild from the thrust axis with its horizontal part shrunk, keeping the heading
        w, x, y, z = q
        z_axis = np.array([2 * (x * z + w * y), 2 * (y * z - w * x), 1 - 2 * (x * x + y * y)])
        x_axis = np.array([1 - 2 * (y * y + z * z), 2 * (x * y + w * z), 2 * (x * z - w * y)])
        yaw = math.atan2(x_axis[1], x_axis[0])
        h = z_axis[:2]
        hn = float(np.linalg.norm(h))
        tan_max = math.tan(limits.max_tilt_rad * 0.999)
        z_new = (
            np.array([h[0] / hn * tan_max, h[1] / hn * tan_max, 1.0])
            if hn > 1e-12
            else np.array([0.0, 0.0, 1.0])
        )
        q = quat_from_z_axis(z_new, yaw)
        ev.append("clamped_tilt")
    thr = float(thrust_n)
    if not math.isfinite(thr):
        thr = float(fallback_thrust_n)
        ev.append("nonfinite_thrust")
    if not math.isfinite(thr):
        thr = 0.5 * (limits.thrust_min_n + limits.thrust_max_n)
    if thr < limits.thrust_min_n or thr > limits.thrust_max_n:
        thr = min(max(thr, limits.thrust_min_n), limits.thrust_max_n)
        ev.append("clamped_thrust")
    rate = np.asarray(rate_radps, dtype=float).reshape(-1)
    if rate.shape != (3,) or not _finite(rate):
        rate = np.zeros(3)
        ev.append("nonfinite_rate")
    if float(np.max(np.abs(rate))) > limits.max_rate_radps:
        rate = _clip(rate, -limits.max_rate_radps, limits.max_rate_radps)
        ev.append("clamped_rate")
    return AttitudeSetpoint(
        t_s=float(t_s) if math.isfinite(t_s) else 0.0,
        q_enu_flu_wxyz=q,
        thrust_n=thr,
        body_rate_flu_radps=rate,
        status=status,
        events=tuple(ev),
        solve_ms=float(solve_ms),
    )


@dataclass
class _RefTable:
    """Dense reference of one plan on the absolute clock: rows [state(13), rotor thrust(4)]."""

    t_abs: FloatArray  # (M,)
    rows: FloatArray  # (M, 17)
    t_end_abs: float
    # past the end: [q_wxyz, omega, rotor thrusts] (11,) of steady flight at the extrapolated
    # velocity, then of a hover at rest (no acceleration either way)
    post_moving: FloatArray
    post_rest: FloatArray

    post_descent_mps: float = 0.0
    post_max_s: float = math.inf

    @staticmethod
    def from_plan(
        plan: Plan, dt_s: float, post_descent_mps: float = 0.0, post_max_s: float = math.inf
    ) -> _RefTable:
        t_rel = np.arange(0.0, plan.t_f_s + 1e-9, dt_s)
        if t_rel[-1] < plan.t_s[-1]:
            t_rel = np.append(t_rel, plan.t_s[-1])
        states, thrusts = plan.sample_many(t_rel)
        rows = np.hstack([states, thrusts])
        v_post = rows[-1, 3:6] - np.array([0.0, 0.0, post_descent_mps])
        yaw = yaw_from_quat(rows[-1, 6:10])
        yaw = yaw if math.isfinite(yaw) else 0.0
        return _RefTable(
            t_abs=t_rel + plan.t0_s,
            rows=rows,
            t_end_abs=float(t_rel[-1] + plan.t0_s),
            post_descent_mps=post_descent_mps,
            post_max_s=post_max_s,
            post_moving=_steady_flight(plan.params, v_post, yaw),
            post_rest=_steady_flight(plan.params, np.zeros(3), yaw),
        )

    def sample(self, t_abs: FloatArray) -> FloatArray:
        """(K, 17) references at absolute times; past the end: position extrapolated with the final
        velocity (the carrier keeps moving) plus ``post_descent_mps`` downwards for ``post_max_s``,
        then held at rest there, with the attitude and thrusts of that steady motion (the last
        row's, which may be a turn's or a brake's, would be an acceleration the reference no longer
        has: the closed form, whose feed-forward is the reference's acceleration, held 0.8 m off a
        resting reference on it)."""
        t = np.asarray(t_abs, dtype=float)
        tc = _clip(t, self.t_abs[0], self.t_abs[-1])
        j = _clip(np.searchsorted(self.t_abs, tc, side="right") - 1, 0, len(self.t_abs) - 2)
        t0 = self.t_abs[j]
        t1 = self.t_abs[j + 1]
        a = ((tc - t0) / np.maximum(t1 - t0, 1e-12))[:, None]
        out = (1.0 - a) * self.rows[j] + a * self.rows[j + 1]
        extra = np.maximum(t - self.t_end_abs, 0.0)[:, None]
        v_post = self.rows[-1, 3:6] - np.array([0.0, 0.0, self.post_descent_mps])
        out[:, 0:3] += np.minimum(extra, self.post_max_s) * v_post
        past = extra[:, 0] > 0
        rest = extra[:, 0] > self.post_max_s
        out[past, 3:6] = v_post
        out[rest, 3:6] = 0.0
        out[past & ~rest, 6:17] = self.post_moving
        out[rest, 6:17] = self.post_rest
        qn = np.sqrt(np.sum(out[:, 6:10] ** 2, axis=1, keepdims=True))
        out[:, 6:10] /= np.maximum(qn, 1e-12)
        return out


def _steady_flight(params: QuadrotorParams, v_enu_mps: FloatArray, yaw_rad: float) -> FloatArray:
    """(11,) [q_wxyz, omega_flu (0), rotor thrusts (N, equal)] of unaccelerated flight at
    ``v_enu_mps``: the thrust cancels gravity and the model's drag, heading ``yaw_rad``; the rotor
    thrusts within the vehicle's bounds."""
    f = np.array([0.0, 0.0, params.gravity_mps2]) - params.drag_accel(v_enu_mps)
    each = min(
        max(params.mass_kg * float(np.linalg.norm(f)) / 4.0, params.rotor_thrust_min_n),
        params.rotor_thrust_max_n,
    )
    return np.concatenate([quat_from_z_axis(f, yaw_rad), np.zeros(3), np.full(4, each)])


@dataclass
class _Solution:
    t_abs: float
    x: FloatArray  # (N+1, nx)
    u: FloatArray  # (N, nu)


@dataclass
class TrackerStats:
    ticks: int = 0
    fallbacks: int = 0
    events: list[str] = field(default_factory=list)


class NmpcTracker:
    """RTI NMPC (one GN-SQP step per :meth:`update`) tracking the current plan.

    Usage: ``set_plan(plan)`` (plan clock: absolute time ``plan.t0_s + t_rel``), then
    ``update(t_s, state13)`` at the control rate. Thread-unsafe, allocation-light.
    """

    def __init__(self, params: QuadrotorParams, config: NmpcConfig | None = None) -> None:
        self.params = params
        self.config = config or NmpcConfig()
        c = self.config
        self.limits = SetpointLimits.from_params(params, c.max_tilt_deg, c.max_rate_radps)
        self.n = c.n_intervals
        self.dt = c.horizon_s / c.n_intervals
        self.nx = 10 if c.model == "rate" else 13
        self._rate_inputs = c.model in ("rate", "rate_lag")
        self.nu = 4
        self._ref: _RefTable | None = None
        self._ref_old: _RefTable | None = None
        self._blend_start = -math.inf
        self._sol: _Solution | None = None
        self._u_last: FloatArray | None = None
        self.stats = TrackerStats()
        self._build()

    # ---------------------------------------------------------------- build
    def _build(self) -> None:
        import casadi as ca

        from planning.model import dynamics_function

        c, p = self.config, self.params
        nx, nu, n, dt = self.nx, self.nu, self.n, self.dt
        f13 = dynamics_function(p)
        xs = ca.SX.sym("x", nx)
        us = ca.SX.sym("u", nu)
        if c.model == "rate":
            xdot = f13(ca.vertcat(xs, us[1:4]), ca.repmat(us[0] / 4.0, 4, 1))[0:10]
        elif c.model == "rate_lag":
            # PX4's rate loop as a first-order lag from the commanded to the actual body rate
            kin = f13(xs, ca.repmat(us[0] / 4.0, 4, 1))[0:10]
            xdot = ca.vertcat(kin, (us[1:4] - xs[10:13]) / c.rate_time_constant_s)
        else:
            xdot = f13(xs, us)
        # external acceleration (m/s^2, ENU: wind, drag, model error) estimated by the state filter,
        # held constant over the horizon: offset-free tracking without an integrator in the QP
        bs = ca.SX.sym("accel_bias", 3)
        xdot = xdot + ca.vertcat(ca.DM.zeros(3), bs, ca.DM.zeros(nx - 6))
        f = ca.Function("f", [xs, us, bs], [xdot])
        k1 = f(xs, us, bs)
        k2 = f(xs + dt / 2 * k1, us, bs)
        k3 = f(xs + dt / 2 * k2, us, bs)
        k4 = f(xs + dt * k3, us, bs)
        fd = ca.Function("fd", [xs, us, bs], [xs + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)])
        self._fd = fd

        xk = [ca.SX.sym(f"x{k}", nx) for k in range(n + 1)]
        uk = [ca.SX.sym(f"u{k}", nu) for k in range(n)]
        w_parts: list[Any] = []
        for k in range(n):
            w_parts += [xk[k], uk[k]]
        w_parts.append(xk[n])
        w = ca.vertcat(*w_parts)
        x0 = ca.SX.sym("x0", nx)
        xr = ca.SX.sym("xr", nx, n + 1)
        ur = ca.SX.sym("ur", nu, n)
        u_prev = ca.SX.sym("u_prev", nu)
        bias = ca.SX.sym("bias", 3)
        par = ca.vertcat(x0, ca.vec(xr), ca.vec(ur), u_prev, bias)

        sq = np.sqrt
        wx = [*c.weight_pos, *c.weight_vel] + [c.weight_quat] * 4
        if c.model == "full":
            wx += [c.weight_rate] * 3
            wu = [c.weight_rotor] * 4
        elif c.model == "rate_lag":
            wx += [c.weight_rate] * 3
            wu = [c.weight_thrust] + [c.weight_rate] * 3
        else:
            wu = [c.weight_thrust] + [c.weight_rate] * 3
        wx_s = ca.DM(sq(np.array(wx)))
        wu_s = ca.DM(sq(np.array(wu)))
        res: list[Any] = []
        for k in range(n):
            res.append(wx_s * (xk[k] - xr[:, k]))
            res.append(wu_s * (uk[k] - ur[:, k]))
        res.append(np.sqrt(c.terminal_scale) * wx_s * (xk[n] - xr[:, n]))
        res.append(np.sqrt(c.weight_du) * (uk[0] - u_prev))
        r = ca.vertcat(*res)

        # constraint rows in stage order (dynamics of stage k, then stage k's tilt) so that
        # structure-exploiting QP solvers (hpipm) detect the OCP; x_0 is fixed by bounds.
        g_parts: list[Any] = []
        lbg: list[float] = []
        ubg: list[float] = []
        s2 = math.sin(math.radians(c.max_tilt_deg) / 2.0) ** 2
        for k in range(n):
            g_parts.append(fd(xk[k], uk[k], bias) - xk[k + 1])
            lbg += [0.0] * nx
            ubg += [0.0] * nx
            if k >= 2:
                g_parts.append(xk[k][7] ** 2 + xk[k][8] ** 2)
                lbg.append(-np.inf)
                ubg.append(s2)
        g_parts.append(xk[n][7] ** 2 + xk[n][8] ** 2)
        lbg.append(-np.inf)
        ubg.append(s2)
        g = ca.vertcat(*g_parts)
        _ = x0  # x0 enters through the bounds on x_0 (see update)

        jr = ca.jacobian(r, w)
        hess = ca.mtimes(jr.T, jr)
        grad = ca.mtimes(jr.T, r)
        jg = ca.jacobian(g, w)
        self._qp_data = ca.Function("qp_data", [w, par], [hess, grad, jg, g])
        self._qp_data_sx = self._qp_data
        opts: dict[str, Any] = {"error_on_fail": False}
        if c.qp_solver == "osqp":
            opts["osqp"] = {
                "verbose": False,
                "eps_abs": 1e-5,
                "eps_rel": 1e-5,
                "max_iter": 400,
                "polish": False,
            }
            opts["warm_start_primal"] = True
            opts["warm_start_dual"] = True
        elif c.qp_solver == "qpoases":
            opts.update({"printLevel": "none", "sparse": True})
        elif c.qp_solver in ("qrqp",):
            opts.update({"print_iter": False, "print_header": False, "print_info": False})
        plugin_keys = ("hpipm", "osqp", "qpoases", "qrqp", "proxqp", "daqp", "highs")
        for key, val in c.qp_options:
            if key in plugin_keys and key != c.qp_solver:
                continue  # options meant for another QP plugin
            opts[key] = val
        self._qp = ca.conic("nmpc_qp", c.qp_solver, {"h": hess.sparsity(), "a": jg.sparsity()}, opts)
        nw = w.shape[0]
        self._nw = nw
        lbw = np.full(nw, -np.inf)
        ubw = np.full(nw, np.inf)
        stride = nx + nu
        for k in range(n):
            off = k * stride + nx
            if self._rate_inputs:
                lbw[off] = self.limits.thrust_min_n + c.thrust_margin_n
                ubw[off] = self.limits.thrust_max_n - c.thrust_margin_n
                lbw[off + 1 : off + 4] = -c.max_rate_radps
                ubw[off + 1 : off + 4] = c.max_rate_radps
            else:
                lbw[off : off + 4] = p.rotor_thrust_min_n
                ubw[off : off + 4] = p.rotor_thrust_max_n
        self._lbw, self._ubw = lbw, ubw
        self._lbg = np.array(lbg)
        self._ubg = np.array(ubg)
        self._lam_a: Any = None
        self._lam_x: Any = None
        self._n_par = int(par.shape[0])
        self._make_rti(self._qp_data)
        self._lam_x0 = np.zeros(nw)
        self._lam_a0 = np.zeros(int(g.shape[0]))
        idx_x = np.array([[k * stride + i for i in range(nx)] for k in range(n + 1)])
        idx_u = np.array([[k * stride + nx + i for i in range(nu)] for k in range(n)])
        self._idx_x, self._idx_u = idx_x, idx_u

    def _make_rti(self, qp_data: Any) -> None:
        """Build the per-tick function around ``qp_data(w, par) -> (H, grad, A, g)``."""
        import casadi as ca

        nw = self._nw
        nc = int(self._lbg.shape[0])
        w_m = ca.MX.sym("w", nw)
        par_m = ca.MX.sym("par", self._n_par)
        lbx_m = ca.MX.sym("lbx", nw)
        ubx_m = ca.MX.sym("ubx", nw)
        lamx_m = ca.MX.sym("lam_x0", nw)
        lama_m = ca.MX.sym("lam_a0", nc)
        h_m, g_m, a_m, c_m = qp_data(w_m, par_m)
        lba_m = ca.DM(self._lbg) - c_m
        uba_m = ca.DM(self._ubg) - c_m
        qs = self._qp(
            h=h_m,
            g=g_m,
            a=a_m,
            lba=lba_m,
            uba=uba_m,
            lbx=lbx_m,
            ubx=ubx_m,
            lam_x0=lamx_m,
            lam_a0=lama_m,
        )
        dw_m = qs["x"]
        adw = ca.mtimes(a_m, dw_m)
        viol = ca.mmax(
            ca.vertcat(
                ca.fmax(lba_m - adw, 0),
                ca.fmax(adw - uba_m, 0),
                ca.fmax(lbx_m - dw_m, 0),
                ca.fmax(dw_m - ubx_m, 0),
            )
        )
        self._rti = ca.Function(
            "nmpc_rti",
            [w_m, par_m, lbx_m, ubx_m, lamx_m, lama_m],
            [w_m + dw_m, qs["lam_x"], qs["lam_a"], viol],
        )

    @property
    def qp_data_function(self) -> Any:
        """The CasADi ``qp_data(w, par) -> (H, grad, A, g)`` (SX) this tracker linearizes with:
        what a code generator compiles (see ``companion.closed_loop.compile_tracker``)."""
        return self._qp_data_sx

    def use_qp_data(self, fn: Any) -> None:
        """Swap in an equivalent ``qp_data`` (e.g. compiled C of :attr:`qp_data_function`).

        Checked on a probe point against the symbolic one, so a stale or wrong library is refused
        (ValueError) instead of flown.
        """
        ref = self._qp_data_sx
        if fn.n_in() != 2 or fn.n_out() != 4 or fn.size1_in(0) != self._nw:
            raise ValueError("qp_data replacement has the wrong signature")
        rng = np.random.default_rng(7)
        w = rng.normal(0.0, 0.3, self._nw)
        par = rng.normal(0.0, 0.3, self._n_par)
        for a, b in zip(ref(w, par), fn(w, par), strict=True):
            if a.sparsity() != b.sparsity() or float(np.max(np.abs(np.asarray(a - b)))) > 1e-9:
                raise ValueError("qp_data replacement does not match the model")
        self._make_rti(fn)

    # ---------------------------------------------------------------- plans
    def set_plan(self, plan: Plan, t_now_s: float | None = None) -> None:
        """Track ``plan`` from now on. With a previous plan, the reference blends from the old to
        the new one over ``plan_blend_s`` (no jump in the setpoint)."""
        table = _RefTable.from_plan(
            plan, self.config.ref_table_dt_s, self.config.post_plan_descent_mps, self.config.post_plan_max_s
        )
        if self._ref is not None and t_now_s is not None and self.config.plan_blend_s > 0:
            self._ref_old = self._ref
            self._blend_start = float(t_now_s)
        else:
            self._ref_old = None
        self._ref = table

    def switch_offset(self, plan: Plan, t_now_s: float) -> FloatArray | None:
        """(3,) ENU m: ``plan``'s start position (the vehicle's predicted position, for a replan)
        minus the reference being tracked at that time (``plan.t0_s``, or ``t_now_s`` if later);
        None without a reference. Measured before :meth:`set_plan`: what a switch to ``plan``
        resets of the tracking error (each replan starts from the vehicle, so a systematic error,
        such as a lag, keeps being reset and the tracking RMSE does not show all of it)."""
        if self._ref is None or not math.isfinite(t_now_s):
            return None
        t = max(float(t_now_s), plan.t0_s)
        d = plan.sample(t - plan.t0_s).state[0:3] - self._sample(np.array([t]))[0, 0:3]
        return d if _finite(d) else None

    @property
    def has_plan(self) -> bool:
        return self._ref is not None

    def _reference(self, t_nodes: FloatArray) -> FloatArray:
        """The reference at the horizon's nodes (update's), the blend dropped once it is over."""
        if self._ref_old is not None and t_nodes[0] - self._blend_start >= self.config.plan_blend_s:
            self._ref_old = None
        return self._sample(t_nodes)

    def _sample(self, t_nodes: FloatArray) -> FloatArray:
        """(K, 17) the reference at absolute times (blended across a plan switch); changes nothing,
        so a look ahead cannot end a blend the ticks before it still need."""
        assert self._ref is not None
        ref = self._ref.sample(t_nodes)
        if self._ref_old is not None:
            a = (t_nodes[0] - self._blend_start) / self.config.plan_blend_s
            if a < 1.0:
                a = max(a, 0.0)
                old = self._ref_old.sample(t_nodes)
                # keep quaternion signs consistent before mixing
                sgn = np.sign(np.sum(old[:, 6:10] * ref[:, 6:10], axis=1, keepdims=True))
                old[:, 6:10] *= np.where(sgn == 0, 1.0, sgn)
                ref = a * ref + (1.0 - a) * old
                ref[:, 6:10] /= np.linalg.norm(ref[:, 6:10], axis=1, keepdims=True)
        return ref

    def reference_at(self, t_s: float) -> FloatArray:
        """(17,) the reference being tracked at absolute ``t_s`` (blended across a plan switch):
        state (13,) and rotor thrusts (4,)."""
        if self._ref is None:
            raise RuntimeError("no plan")
        return self._sample(np.array([float(t_s)]))[0].copy()

    def _ref_to_model(self, ref: FloatArray, q_meas: FloatArray) -> tuple[FloatArray, FloatArray]:
        """(N+1, nx) state refs and (N, nu) input refs in the model's variables."""
        xr = ref[:, : self.nx].copy()
        sgn = np.where(xr[:, 6:10] @ q_meas < 0, -1.0, 1.0)
        xr[:, 6:10] *= sgn[:, None]
        if self._rate_inputs:
            ur = np.column_stack([ref[:-1, 13:17].sum(axis=1), ref[:-1, 10:13]])
        else:
            ur = ref[:-1, 13:17].copy()
        return xr, ur

    # ---------------------------------------------------------------- tick
    def update(
        self, t_s: float, state: FloatArray, accel_bias_enu_mps2: FloatArray | None = None
    ) -> AttitudeSetpoint:
        """One control tick at absolute time ``t_s`` from the measured 13-state; always valid.

        ``accel_bias_enu_mps2`` (3,): estimated external acceleration (e.g. from
        :class:`tracking.estimator.StateFilter`), added to the model over the horizon; clipped to
        ``max_bias_mps2`` per axis, non-finite -> zero.
        """
        t_start = time.perf_counter()
        self.stats.ticks += 1
        if self._ref is None:
            raise RuntimeError("NmpcTracker.update called before set_plan")
        x_meas = np.asarray(state, dtype=float).reshape(-1)
        t_nodes: FloatArray = np.asarray(
            t_s + self.dt * np.arange(self.n + 1) if math.isfinite(t_s) else np.zeros(self.n + 1),
            dtype=np.float64,
        )
        ref = self._reference(t_nodes)
        hover_n = 4.0 * self.params.hover_rotor_thrust_n
        ff_thrust = float(ref[0, 13:17].sum())
        if not math.isfinite(ff_thrust):
            ff_thrust = hover_n
        if x_meas.shape != (13,) or not _finite(x_meas):
            return self._fallback(t_s, ref, ("nonfinite_state",), t_start)
        qn = float(np.linalg.norm(x_meas[6:10]))
        if qn < 1e-6:
            return self._fallback(t_s, ref, ("nonfinite_state",), t_start)
        x_meas = x_meas.copy()
        x_meas[6:10] /= qn
        x0 = x_meas[: self.nx]
        xr, ur = self._ref_to_model(ref, x0[6:10])
        u_prev = self._u_last if self._u_last is not None else ur[0]
        w_bar = self._warm_start(t_s, x0, xr, ur)
        bias = np.zeros(3)
        if accel_bias_enu_mps2 is not None:
            b = np.asarray(accel_bias_enu_mps2, dtype=float).reshape(-1)
            if b.shape == (3,) and _finite(b):
                bias = _clip(b, -self.config.max_bias_mps2, self.config.max_bias_mps2)
        # ca.vec is column-major: node-major rows of (N+1, nx) flatten to it directly
        par = np.concatenate([x0, xr.reshape(-1), ur.reshape(-1), u_prev, bias])
        lbx = self._lbw - w_bar
        ubx = self._ubw - w_bar
        lbx[self._idx_x[0]] = 0.0  # x_0 = measurement (w_bar holds it)
        ubx[self._idx_x[0]] = 0.0
        lam_x0 = self._lam_x if self._lam_x is not None else self._lam_x0
        lam_a0 = self._lam_a if self._lam_a is not None else self._lam_a0
        try:
            w_dm, lam_x, lam_a, viol = self._rti(w_bar, par, lbx, ubx, lam_x0, lam_a0)
            w_new = np.asarray(w_dm).reshape(-1)
            viol_f = float(viol)
        except RuntimeError:
            self._sol = None
            self._lam_a = self._lam_x = None
            return self._fallback(t_s, ref, ("qp_failed",), t_start)
        if not _finite(w_new):
            self._sol = None
            self._lam_a = self._lam_x = None
            return self._fallback(t_s, ref, ("nonfinite_solution",), t_start)
        if not viol_f <= self.config.qp_feas_tol:
            self._sol = None
            self._lam_a = self._lam_x = None
            return self._fallback(t_s, ref, ("qp_failed",), t_start)
        self._lam_a = lam_a
        self._lam_x = lam_x
        xs = w_new[self._idx_x]
        us = _clip(w_new[self._idx_u], self._lbw[self._idx_u], self._ubw[self._idx_u])
        self._sol = _Solution(t_abs=float(t_s), x=xs, u=us)
        self._u_last = us[0].copy()
        # attitude setpoint: predicted attitude attitude_lookahead_s ahead (nlerp between nodes)
        la = min(max(self.config.attitude_lookahead_s / self.dt, 0.0), float(self.n))
        j = min(int(la), self.n - 1)
        a = la - j
        q_sp = (1 - a) * xs[j, 6:10] + a * xs[j + 1, 6:10]
        lead = min(max(self.config.thrust_lead_s / self.dt, 0.0), float(self.n - 1))
        jl = min(int(lead), self.n - 2)
        al = lead - jl
        if self._rate_inputs:
            thrust = float((1 - al) * us[jl, 0] + al * us[jl + 1, 0])
            rate = us[0, 1:4]
        else:
            thrust = float((1 - al) * us[jl].sum() + al * us[jl + 1].sum())
            rate = (1 - a) * xs[j, 10:13] + a * xs[j + 1, 10:13]
        ms = (time.perf_counter() - t_start) * 1e3
        return validate_setpoint(
            t_s, q_sp, thrust, rate, self.limits, fallback_thrust_n=ff_thrust, solve_ms=ms
        )

    def _warm_start(self, t_s: float, x0: FloatArray, xr: FloatArray, ur: FloatArray) -> FloatArray:
        """Linearization point: the previous solution shifted to the new node times (else the
        reference), with node 0 set to the measurement."""
        w = np.empty(self._nw)
        sol = self._sol
        if sol is None:
            xg, ug = xr.copy(), ur.copy()
        else:
            s = (t_s - sol.t_abs) / self.dt  # shift in nodes (fractional)
            kk = np.arange(self.n + 1) + s
            j = _clip(np.floor(kk).astype(int), 0, self.n - 1)
            a = _clip(kk - j, 0.0, 1.0)[:, None]
            xg = (1 - a) * sol.x[j] + a * sol.x[j + 1]
            ju = _clip(np.floor(kk[:-1] + 0.5).astype(int), 0, self.n - 1)
            ug = sol.u[ju]
            qn = np.sqrt(np.sum(xg[:, 6:10] ** 2, axis=1, keepdims=True))
            xg[:, 6:10] /= np.maximum(qn, 1e-9)
            sgn = np.where(xg[:, 6:10] @ x0[6:10] < 0, -1.0, 1.0)
            xg[:, 6:10] *= sgn[:, None]
        xg[0] = x0
        w[self._idx_x] = xg
        w[self._idx_u] = ug
        return w

    def _fallback(
        self, t_s: float, ref: FloatArray, events: tuple[str, ...], t_start: float
    ) -> AttitudeSetpoint:
        """Plan feed-forward: reference attitude, summed rotor thrust and rates at node 0."""
        self.stats.fallbacks += 1
        self.stats.events.extend(events)
        ms = (time.perf_counter() - t_start) * 1e3
        return validate_setpoint(
            t_s,
            ref[0, 6:10],
            float(ref[0, 13:17].sum()),
            ref[0, 10:13],
            self.limits,
            fallback_thrust_n=4.0 * self.params.hover_rotor_thrust_n,
            status="fallback",
            events=events,
            solve_ms=ms,
        )

    def predicted_states(self) -> FloatArray | None:
        """(N+1, nx) last predicted trajectory (None before the first successful solve)."""
        return None if self._sol is None else self._sol.x.copy()
