"""``avc-lander sim``: plan and fly a scenario in-process (planner + NMPC + simulated vehicle).

Prints a one-screen summary; ``--out RUN.json`` writes the figures (issue 4's keys), ``--plot``
draws the paper's Fig. 5/8 view (planned vs flown 3-D path with the carrier, errors and thrust).
Heavy imports (casadi, cvxpy, matplotlib) happen inside :func:`run`, so ``--help`` stays fast.
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path
from typing import Any

from planning.errors import InputError


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("scenario", metavar="SCENARIO", help="paper-1 .. paper-4 or a .toml path")
    parser.add_argument("--seed", type=int, default=0, help="random seed (noise, gusts)")
    parser.add_argument(
        "--wind",
        type=float,
        default=None,
        metavar="M/S",
        help="mean wind speed (m/s, from the mild default's direction); default: mild (0.54 m/s)",
    )
    parser.add_argument(
        "--mass-error",
        type=float,
        default=None,
        metavar="FRACTION",
        help="true mass = nominal * (1 + FRACTION); default: mild (0.03)",
    )
    parser.add_argument(
        "--no-disturbances", action="store_true", help="ideal vehicle: no wind, noise, lag, latency"
    )
    parser.add_argument("--no-replan", action="store_true", help="fly the first plan only")
    parser.add_argument("--replan-hz", type=float, default=10.0, help="replanning rate (Hz), default 10")
    parser.add_argument("--control-hz", type=float, default=50.0, help="NMPC rate (Hz), default 50")
    parser.add_argument(
        "--model",
        choices=("rate_lag", "rate", "full"),
        default="rate_lag",
        help="NMPC model (default rate_lag: body-rate inputs with PX4's rate-loop lag)",
    )
    parser.add_argument("--qp-solver", default="hpipm", help="CasADi QP plugin for the NMPC (default hpipm)")
    parser.add_argument(
        "--no-compile",
        action="store_true",
        help="do not compile the NMPC linearization to C (gcc, cached in ~/.cache/avc-lander)",
    )
    parser.add_argument("--max-time", type=float, default=15.0, help="timeout (s of sim time)")
    parser.add_argument("--out", type=Path, default=None, metavar="RUN.json")
    parser.add_argument("--plot", type=Path, default=None, metavar="RUN.png")


def _check_args(args: argparse.Namespace) -> None:
    if args.wind is not None and not (math.isfinite(args.wind) and 0.0 <= args.wind <= 15.0):
        raise InputError(f"--wind = {args.wind}: must be in [0, 15] m/s")
    if args.mass_error is not None and not (
        math.isfinite(args.mass_error) and -0.4 <= args.mass_error <= 0.5
    ):
        raise InputError(f"--mass-error = {args.mass_error}: must be in [-0.4, 0.5]")
    if not (math.isfinite(args.replan_hz) and 0.0 < args.replan_hz <= 50.0):
        raise InputError(f"--replan-hz = {args.replan_hz}: must be in (0, 50]")
    if not (math.isfinite(args.control_hz) and 20.0 <= args.control_hz <= 250.0):
        raise InputError(f"--control-hz = {args.control_hz}: must be in [20, 250]")
    if not (math.isfinite(args.max_time) and 0.5 <= args.max_time <= 120.0):
        raise InputError(f"--max-time = {args.max_time}: must be in [0.5, 120] s")
    for opt in (args.out, args.plot):
        if opt is not None and not opt.parent.exists():
            raise InputError(f"{opt}: directory {opt.parent} does not exist")


def disturbances_from_args(args: argparse.Namespace) -> Any:
    """The vehicle's disturbances: ``Disturbances.mild()`` with the CLI's overrides."""
    import dataclasses

    from mav_link.mock.vehicle import Disturbances

    if args.no_disturbances:
        return Disturbances.none()
    d = Disturbances.mild()
    if args.wind is not None:
        wx, wy, wz = d.wind_mean_enu_mps
        n = math.sqrt(wx * wx + wy * wy + wz * wz)
        unit = (wx / n, wy / n, wz / n) if n > 0 else (1.0, 0.0, 0.0)
        d = dataclasses.replace(d, wind_mean_enu_mps=tuple(args.wind * u for u in unit))
    if args.mass_error is not None:
        d = dataclasses.replace(d, mass_error_fraction=args.mass_error)
    return d


def _fmt(v: float | None, scale: float = 1.0, unit: str = "", nd: int = 1) -> str:
    return "n/a" if v is None or not math.isfinite(v) else f"{v * scale:.{nd}f}{unit}"


def summary_text(d: dict[str, Any]) -> str:
    """Human summary of a RUN.json dict."""
    nm, rp = d["nmpc_ms"], d["replan_ms"]
    lines = [
        f"{d['scenario']}: {d['outcome']} at t = {_fmt(d['t_end_s'], nd=2)} s "
        f"(seed {d['seed']}, replan {'on' if d['replan'] else 'off'})",
        f"  touchdown error     {_fmt(d['touchdown_error_m'], 100, ' cm')}"
        f"   relative speed {_fmt(d['touchdown_relative_speed_mps'], 1, ' m/s', 2)}",
        f"  tracking RMSE       {_fmt(d['tracking_rmse_m'], 100, ' cm')}"
        f"   max tilt {_fmt(d['max_tilt_deg'], 1, ' deg')}"
        f"   rotor-thrust violation {_fmt(d['rotor_thrust_violation_n'], 1, ' N', 3)}"
        f" (a rotor on a bound {_fmt(d.get('rotor_saturation_fraction'), 100, ' %', 0)} of the time)",
        f"  NMPC per tick       p50 {_fmt(nm['p50'], 1, ' ms', 2)}  p99 {_fmt(nm['p99'], 1, ' ms', 2)}"
        f"   fallbacks {d['nmpc_fallbacks']}",
        f"  replans             {d['replans']} ({d['replans_failed']} rejected/failed)"
        f"   {_fmt(d['replan_rate_hz'], 1, ' Hz')} over the landing,"
        f" {_fmt(d['replan_rate_active_hz'], 1, ' Hz')} over the {_fmt(d['replan_active_s'], 1, ' s', 1)}"
        " it replans"
        f"   p50 {_fmt(rp['p50'], 1, ' ms', 0)}  p99 {_fmt(rp['p99'], 1, ' ms', 0)}",
    ]
    return "\n".join(lines)


def run(args: argparse.Namespace) -> int:
    from companion.closed_loop import LoopConfig, simulate_scenario
    from planning.scenario import load_scenario
    from tracking.nmpc import NmpcConfig

    _check_args(args)
    try:
        from casadi import has_conic

        if not has_conic(args.qp_solver):
            raise InputError(f"--qp-solver = {args.qp_solver!r}: not available in this CasADi")
    except ImportError as exc:  # pragma: no cover - casadi is a dependency
        raise InputError(f"casadi is not installed: {exc}") from exc
    scenario = load_scenario(args.scenario)
    dist = disturbances_from_args(args)
    loop = LoopConfig(control_hz=args.control_hz, replan_hz=args.replan_hz, max_time_s=args.max_time)
    nmpc = NmpcConfig(model=args.model, qp_solver=args.qp_solver, post_plan_descent_mps=0.2)
    result = simulate_scenario(
        scenario,
        seed=args.seed,
        disturbances=dist,
        replan=not args.no_replan,
        nmpc_config=nmpc,
        loop_config=loop,
        compile_nmpc=not args.no_compile,
    )
    d = result.to_json()
    print(summary_text(d))
    ends = (" touchdown:", " crash:", " timeout", "hit the ground", "non-finite")
    shown = [e for e in d["events"] if any(k in e for k in ends)]
    for e in shown[-3:]:
        print(f"  event: {e}")
    if args.out is not None:
        args.out.write_text(json.dumps(d, indent=1))
        print(f"wrote {args.out}")
    if args.plot is not None:
        plot_run(result, args.plot, scenario)
        print(f"wrote {args.plot}")
    return 0 if d["landed"] else 1


def plot_run(run_result: Any, path: Path, scenario: Any) -> None:
    """Paper Figs. 5/8: 3-D planned vs flown path with the carrier; errors and thrust over time."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    res = run_result.result
    log = res.log
    t = np.asarray(log.t_s)
    p = np.asarray(log.pos_true_m)
    pr = np.asarray(log.pos_ref_m)
    car = np.asarray(log.carrier_m)
    fig = plt.figure(figsize=(13, 7.5))
    ax = fig.add_subplot(1, 2, 1, projection="3d")
    first = res.plans[0]
    tt = np.linspace(0.0, first.t_f_s, 200)
    pp = np.array([first.sample(x).state[0:3] for x in tt])
    ax.plot(pp[:, 0], pp[:, 1], pp[:, 2], "--", color="tab:blue", label="first plan")
    if len(res.plans) > 1:
        last = res.plans[-1]
        tt = np.linspace(0.0, last.t_f_s, 100)
        pl = np.array([last.sample(x).state[0:3] for x in tt])
        ax.plot(pl[:, 0], pl[:, 1], pl[:, 2], ":", color="tab:purple", label="last replan")
    ax.plot(p[:, 0], p[:, 1], p[:, 2], color="tab:red", label="flown")
    tc = np.linspace(0.0, max(t[-1], first.t_f_s), 200)
    cp = np.array([scenario.pad_position_m(x) for x in tc])
    ax.plot(cp[:, 0], cp[:, 1], cp[:, 2], color="tab:gray", label="carrier pad")
    ax.scatter(*car[-1], color="k", marker="x", s=40, label="pad at the end")
    ax.set_xlabel("x east (m)")
    ax.set_ylabel("y north (m)")
    ax.set_zlabel("z up (m)")
    ax.set_title(f"{scenario.name}: {res.outcome}")
    ax.legend(loc="upper left", fontsize=8)
    e = p - pr
    ax1 = fig.add_subplot(3, 2, 2)
    for i, name in enumerate("xyz"):
        ax1.plot(t, 100 * e[:, i], label=f"e_{name}")
    ax1.set_ylabel("position error (cm)")
    ax1.set_title(
        f"RMSE {100 * res.tracking_rmse_m:.1f} cm, touchdown error "
        + (f"{100 * res.touchdown_error_m:.1f} cm" if math.isfinite(res.touchdown_error_m) else "n/a")
    )
    ax1.legend(fontsize=8, ncol=3)
    ax1.grid(alpha=0.3)
    ax2 = fig.add_subplot(3, 2, 4, sharex=ax1)
    rot = np.asarray(log.rotor_thrust_n)
    for i in range(4):
        ax2.plot(t, rot[:, i], lw=0.8, label=f"rotor {i + 1}")
    ax2.axhline(scenario.params.rotor_thrust_min_n, color="k", ls="--", lw=0.8)
    ax2.axhline(scenario.params.rotor_thrust_max_n, color="k", ls="--", lw=0.8)
    ax2.plot(t, np.asarray(log.thrust_cmd_n) / 4.0, color="k", lw=1.2, label="cmd / 4")
    ax2.set_ylabel("rotor thrust (N)")
    ax2.legend(fontsize=7, ncol=5)
    ax2.grid(alpha=0.3)
    ax3 = fig.add_subplot(3, 2, 6, sharex=ax1)
    ax3.plot(t, log.tilt_deg, color="tab:green", label="tilt (deg)")
    ax3.set_ylabel("tilt (deg)")
    ax3b = ax3.twinx()
    ax3b.plot(t, log.nmpc_ms, color="tab:orange", lw=0.6, label="NMPC (ms)")
    ax3b.set_ylabel("NMPC tick (ms)")
    ax3.set_xlabel("time (s)")
    ax3.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
