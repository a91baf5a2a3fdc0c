"""``avc-lander sim``: the guidance core (what ``run`` flies) against the mock's world in virtual time.

Same core, same config, same planner and the same mock (its defaults, ``--seed``, ``--wind``,
``--mass-error``, ``--latency-ms``) as ``avc-lander demo``, without sockets or processes, faster than
real time: the planner's measured compute time (times ``--compute-factor``, a slower companion
computer; or a fixed ``--compute-s``) passes as latency before its plan is delivered. Prints the
service's summary; ``--out RUN.json`` has REPORT.json's keys (plus ``truth``: the mock's own
touchdown / crash and the tracking error against the true position); ``--plot`` draws the flight
as ``demo`` does. Heavy imports happen inside :func:`run`, so ``--help`` stays fast.
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path
from typing import Any

from mav_link.mock.defaults import DEFAULT_ESTIMATOR, DEFAULT_PROFILE, ESTIMATOR_CHOICES
from planning.errors import InputError


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("scenario", metavar="SCENARIO", nargs="?", help="paper-1 .. paper-4 or a .toml path")
    parser.add_argument("--case", type=Path, default=None, metavar="FILE", help="replay a campaign case file")
    parser.add_argument("--seed", type=int, default=0, help="random seed of the mock (noise, gusts)")
    parser.add_argument(
        "--wind", type=float, default=0.0, metavar="M/S", help="mean wind east (m/s), default 0"
    )
    parser.add_argument(
        "--mass-error",
        type=float,
        default=0.0,
        metavar="FRACTION",
        help="true mass = nominal * (1 + FRACTION)",
    )
    parser.add_argument(
        "--latency-ms", type=float, default=0.0, help="extra command latency in the mock (ms)"
    )
    parser.add_argument(
        "--compute-factor",
        type=float,
        default=1.0,
        metavar="X",
        help="the planner's measured compute time x X is its latency (2-4: a Raspberry Pi / Jetson core)",
    )
    parser.add_argument(
        "--compute-s",
        type=float,
        default=None,
        metavar="S",
        help="a fixed modelled planner compute time instead (reproducible runs)",
    )
    parser.add_argument("--config", default=None, metavar="FILE", help="service config (TOML), as for run")
    parser.add_argument(
        "--profile",
        default=DEFAULT_PROFILE,
        metavar="NAME|PATH",
        help=f"mock profile, as for mock (default {DEFAULT_PROFILE}; ideal: the v0.1 mock)",
    )
    parser.add_argument(
        "--estimator",
        default=DEFAULT_ESTIMATOR,
        choices=ESTIMATOR_CHOICES,
        help="the mock's state estimate, as for mock (default auto: vision for px4-sih)",
    )
    parser.add_argument(
        "--airframe",
        default=None,
        metavar="NAME|PATH",
        help="the vehicle the service models (default: the profile's service_airframe)",
    )
    parser.add_argument(
        "--no-compile",
        action="store_true",
        help="do not compile the NMPC linearization to C (gcc, cached in ~/.cache/avc-lander)",
    )
    parser.add_argument(
        "--max-time", type=float, default=60.0, help="timeout (s of virtual time), default 60"
    )
    parser.add_argument("--out", type=Path, default=None, metavar="RUN.json")
    parser.add_argument("--plot", type=Path, default=None, metavar="RUN.png")


def _check_args(args: argparse.Namespace) -> None:
    if not (math.isfinite(args.wind) and 0.0 <= args.wind <= 15.0):
        raise InputError(f"--wind = {args.wind}: must be in [0, 15] m/s")
    if not (math.isfinite(args.mass_error) and -0.3 <= args.mass_error <= 0.5):
        raise InputError(f"--mass-error = {args.mass_error}: must be in [-0.3, 0.5]")
    if not (math.isfinite(args.compute_factor) and 0.1 <= args.compute_factor <= 20.0):
        raise InputError(f"--compute-factor = {args.compute_factor}: must be in [0.1, 20]")
    if args.compute_s is not None and not (math.isfinite(args.compute_s) and 0.0 <= args.compute_s <= 5.0):
        raise InputError(f"--compute-s = {args.compute_s}: must be in [0, 5] s")
    if not (math.isfinite(args.max_time) and 0.5 <= args.max_time <= 300.0):
        raise InputError(f"--max-time = {args.max_time}: must be in [0.5, 300] s")
    for opt in (args.out, args.plot):
        if opt is not None and not opt.parent.exists():
            raise InputError(f"{opt}: directory {opt.parent} does not exist")
    if args.plot is not None:
        from companion.plots import require_matplotlib

        require_matplotlib(f"--plot {args.plot}")


def run(args: argparse.Namespace) -> int:
    import dataclasses

    from companion.cmd_run import succeeded, summary_line
    from companion.config import load_config
    from companion.status import write_json
    from companion.virtual import VirtualFlight, mock_world
    from planning.scenario import load_scenario

    if args.case is not None:  # a campaign case (companion.campaign): its own scenario and settings
        from companion.campaign.replay import replay_case

        return replay_case(args.case, args.out)
    if args.scenario is None:
        raise InputError("SCENARIO: missing (or --case FILE)")
    _check_args(args)
    sc = load_scenario(args.scenario)  # InputError on a bad name, before anything is built
    cfg = dataclasses.replace(load_config(args.config), scenario=args.scenario)
    from mav_link.mock.profile import load_profile

    prof = load_profile(args.profile)
    # the service configured for the vehicle the mock flies: its airframe and its MC_ROLL_P
    cfg = dataclasses.replace(
        cfg, vehicle=dataclasses.replace(cfg.vehicle, attitude_p_gain=prof.attitude_p_gain)
    )
    airframe = prof.service_airframe if args.airframe is None else args.airframe
    if airframe:
        from planning.scenario import load_airframe

        load_airframe(airframe)
        cfg = dataclasses.replace(cfg, vehicle=dataclasses.replace(cfg.vehicle, airframe=airframe))
    world = mock_world(
        [
            "--scenario",
            args.scenario,
            "--profile",
            args.profile,
            "--estimator",
            args.estimator,
            "--seed",
            str(args.seed),
            "--wind",
            str(args.wind),
            "--mass-error",
            str(args.mass_error),
            "--latency-ms",
            str(args.latency_ms),
        ]
    )
    vf = VirtualFlight(
        cfg,
        world,
        compute_factor=args.compute_factor,
        compute_s=args.compute_s,
        compile_nmpc=not args.no_compile,
    )
    rep = vf.run(args.max_time)
    rep["seed"] = args.seed
    print(summary_line(rep))
    from companion.status import truth_line

    print(f"{truth_line(rep['truth'])}; {rep['duration_s']:.1f} s of flight in {rep['wall_s']:.1f} s wall")
    if args.out is not None:
        write_json(args.out, rep)
        print(f"wrote {args.out}")
    if args.plot is not None:
        from companion.cmd_demo import plot_flight

        r = vf.core.rec
        trace: dict[str, Any] = {
            "t_s": r.trace_t,
            "pos_enu_m": r.trace_pos,
            "ref_enu_m": r.trace_ref,
            "carrier_enu_m": r.trace_carrier,
            "state": r.trace_state,
        }
        plot_flight(trace, rep, args.plot, sc.name)
        print(f"wrote {args.plot}")
    return 0 if succeeded(rep) else 1
