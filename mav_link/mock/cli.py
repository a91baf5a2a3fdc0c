"""``avc-lander mock``: the PX4-like MAVLink mock (lander system 1 + carrier system 2) over UDP.

Kept light at import time (``--help`` imports every command module): numpy, pymavlink and the
simulator are imported inside :func:`run`.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable
from typing import TYPE_CHECKING

from mav_link.mock.defaults import DEFAULT_ESTIMATOR, DEFAULT_PROFILE, ESTIMATOR_CHOICES
from planning.errors import InputError

if TYPE_CHECKING:
    from mav_link.mock.px4_behaviour import MockWorld


def host_port(text: str) -> tuple[str, int]:
    """``HOST:PORT`` (or a bare port, on 127.0.0.1) as (host, port); argparse type."""
    host, sep, port = text.rpartition(":")
    if not sep:
        host, port = "127.0.0.1", text
    try:
        p = int(port)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: expected HOST:PORT") from None
    if not (1 <= p <= 65535) or not host:
        raise argparse.ArgumentTypeError(f"{text!r}: port must be 1..65535 and host non-empty")
    return host, p


def _port(text: str) -> int:
    try:
        p = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: expected a port number") from None
    if not (0 <= p <= 65535):
        raise argparse.ArgumentTypeError(f"{text!r}: port must be 0..65535")
    return p


def _vec3(text: str) -> tuple[float, float, float]:
    parts = text.replace(" ", "").split(",")
    try:
        vals = [float(v) for v in parts]
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: expected E,N,U in metres") from None
    if len(vals) != 3 or not all(abs(v) < 1e5 for v in vals):
        raise argparse.ArgumentTypeError(f"{text!r}: expected three finite numbers E,N,U")
    return vals[0], vals[1], vals[2]


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--scenario", default="paper-4", help="shipped scenario name or TOML file (default paper-4)"
    )
    parser.add_argument(
        "--profile",
        default=DEFAULT_PROFILE,
        metavar="NAME|PATH",
        help=f"vehicle and PX4 profile: 'px4-sih' (default {DEFAULT_PROFILE}: PX4 SITL's SIH quadx, its "
        "physics, PX4's loops, EKF-like errors, PX4's land detector and traffic), 'ideal' (the v0.1 "
        "mock, for unit tests of the method) or a TOML file",
    )
    parser.add_argument(
        "--estimator",
        choices=ESTIMATOR_CHOICES,
        default=DEFAULT_ESTIMATOR,
        help="position/velocity estimate: 'auto' (default: 'vision' where the profile's own is EKF2 "
        "on GPS, as px4-sih's, else the profile's), 'profile' (the profile's own), 'truth' (+ white "
        "noise), 'gps' (EKF2 with GPS: origin off the ground, drifting bias, independent per "
        "vehicle: the service then refuses the terminal descent) or 'vision' (mocap-grade external "
        "vision: one shared frame, mm-cm errors)",
    )
    parser.add_argument(
        "--target",
        type=host_port,
        default=("127.0.0.1", 14540),
        help="HOST:PORT to send to, like PX4 SITL's onboard link (127.0.0.1:14540)",
    )
    parser.add_argument(
        "--bind",
        type=_port,
        default=14580,
        help="local UDP port to bind (default 14580); peers that send here are answered too",
    )
    parser.add_argument("--bind-host", default="0.0.0.0", help="local address (default 0.0.0.0)")
    parser.add_argument("--seed", type=int, default=0, help="random seed (gusts, sensor noise)")
    parser.add_argument(
        "--wind",
        type=float,
        default=0.0,
        metavar="M/S",
        help="mean wind speed blowing toward +east (ENU x), m/s",
    )
    parser.add_argument(
        "--gust",
        type=float,
        default=None,
        metavar="M/S",
        help="gust standard deviation (Ornstein-Uhlenbeck), m/s (default wind/4)",
    )
    parser.add_argument(
        "--drag",
        type=float,
        default=0.05,
        metavar="N/(M/S)",
        help="ideal profile: linear drag on air-relative velocity (default 0.05; 0.6 reproduces PX4 SIH "
        "quadx's recorded climb response); a sih profile has its own (SIH_KDV)",
    )
    parser.add_argument(
        "--mass-error", type=float, default=0.0, help="true mass = nominal * (1 + this), e.g. 0.05"
    )
    parser.add_argument(
        "--latency-ms", type=float, default=0.0, help="extra command latency applied to setpoints (ms)"
    )
    parser.add_argument(
        "--noise",
        type=float,
        default=1.0,
        help="noise scale (ideal: 1 = 1 cm / 1 cm/s / 0.1 deg; px4-sih: the profile's white noise of "
        "the estimate and SIH's gyro noise; 0 = none, biases and origin errors stay)",
    )
    parser.add_argument(
        "--hover-thrust",
        type=float,
        default=None,
        help="normalized thrust that holds hover (MPC_THR_HOVER); default: the profile's, else 0.5 "
        "(a sih profile's true hover follows from its mass and rotors)",
    )
    parser.add_argument("--speed", type=float, default=1.0, help="sim speed x real time (default 1)")
    parser.add_argument(
        "--duration",
        type=float,
        default=None,
        metavar="S",
        help="stop after S simulated seconds (default: run until SIGINT/SIGTERM)",
    )
    parser.add_argument(
        "--start-on-ground",
        action="store_true",
        help="start disarmed on the ground below the scenario start (default: "
        "airborne at the start state, armed in AUTO.LOITER)",
    )
    parser.add_argument(
        "--carrier-origin-offset",
        type=_vec3,
        default=None,
        metavar="E,N,U",
        help="give the carrier its own local origin this far from the lander's "
        "(m), to exercise the GLOBAL_POSITION_INT path",
    )
    parser.add_argument(
        "--carrier-target",
        type=host_port,
        default=None,
        metavar="HOST:PORT",
        help="put the carrier (system 2) on a link of its own, sending here (default: the carrier "
        "shares the lander's link)",
    )
    parser.add_argument(
        "--carrier-bind",
        type=_port,
        default=None,
        metavar="PORT",
        help="local UDP port of the carrier's own link (alone: it answers whoever talks to it there; "
        "with --carrier-target and no --carrier-bind: any free port)",
    )
    parser.add_argument(
        "--gcs-target",
        type=host_port,
        default=None,
        metavar="HOST:PORT",
        help="add a GCS link (as PX4 SITL's, 18570 -> 14550) sending here: the lander's HEARTBEAT and "
        "STATUSTEXT, and the companion's STATUSTEXT / NAMED_VALUE_FLOAT forwarded while MAV_1_FORWARD = 1",
    )
    parser.add_argument(
        "--gcs-bind",
        type=_port,
        default=None,
        metavar="PORT",
        help="local UDP port of the GCS link (alone: it sends to whoever talks to it there; with "
        "--gcs-target and no --gcs-bind: any free port)",
    )
    parser.add_argument("--pad-radius", type=float, default=0.25, help="carrier pad radius, m (default 0.25)")
    parser.add_argument(
        "--touchdown-speed",
        type=float,
        default=0.5,
        help="largest relative speed of a touchdown, m/s (default 0.5; PX4's own AUTO.LAND descends at 0.7)",
    )
    parser.add_argument(
        "--carrier-error",
        type=float,
        default=0.0,
        metavar="M",
        help="RMS of a smooth random wander of the carrier off the scenario's motion, per "
        "horizontal axis (m; the recorded PX4 carrier: ~0.3)",
    )
    parser.add_argument(
        "--tlog", default=None, metavar="PATH", help="record every packet in and out to a .tlog (appends)"
    )
    parser.add_argument(
        "--truth-log",
        default=None,
        metavar="FILE",
        help="at exit, write the lander's true position (ENU m) against the host's monotonic clock "
        "every 10 ms, and whether it touched down or crashed, as JSON (what `avc-lander demo` "
        "compares the service's references with)",
    )
    parser.add_argument("--quiet", action="store_true", help="log only warnings and the summary")


def build_world(args: argparse.Namespace, log: Callable[[str], None]) -> MockWorld:
    """MockWorld from parsed arguments (raises InputError on bad values)."""
    import math

    import numpy as np

    from mav_link.mock.profile import load_profile
    from mav_link.mock.px4_behaviour import MockConfig, MockWorld
    from mav_link.mock.vehicle import Disturbances

    prof = load_profile(args.profile).resolve_estimator(args.estimator)
    if args.hover_thrust is None:
        args.hover_thrust = prof.hover_thrust if prof.hover_thrust is not None else 0.5
    for name in ("wind", "drag", "mass_error", "latency_ms", "noise", "hover_thrust", "speed"):
        v = getattr(args, name)
        if not math.isfinite(v):
            raise InputError(f"--{name.replace('_', '-')} = {v}: must be finite")
    if args.seed < 0:
        raise InputError(f"--seed = {args.seed}: must be >= 0")
    if args.speed <= 0 or args.speed > 100:
        raise InputError(f"--speed = {args.speed}: must be in (0, 100]")
    if args.duration is not None and not (math.isfinite(args.duration) and args.duration > 0):
        raise InputError(f"--duration = {args.duration}: must be > 0")
    if not (0.1 <= args.hover_thrust <= 0.9):
        raise InputError(f"--hover-thrust = {args.hover_thrust}: must be in [0.1, 0.9]")
    if not (0.0 <= args.drag <= 5.0):
        raise InputError(f"--drag = {args.drag}: must be in [0, 5] N/(m/s)")
    if not (math.isfinite(args.carrier_error) and 0.0 <= args.carrier_error <= 10.0):
        raise InputError(f"--carrier-error = {args.carrier_error}: must be in [0, 10] m")
    if not (-0.3 <= args.mass_error <= 0.5):
        raise InputError(f"--mass-error = {args.mass_error}: must be in [-0.3, 0.5]")
    if not (0.0 <= args.latency_ms <= 1000.0):
        raise InputError(f"--latency-ms = {args.latency_ms}: must be in [0, 1000]")
    if not (math.isfinite(args.pad_radius) and 0.05 <= args.pad_radius <= 5.0):
        raise InputError(f"--pad-radius = {args.pad_radius}: must be in [0.05, 5] m")
    if not (math.isfinite(args.touchdown_speed) and 0.05 <= args.touchdown_speed <= 5.0):
        raise InputError(f"--touchdown-speed = {args.touchdown_speed}: must be in [0.05, 5] m/s")
    if not (0.0 <= args.noise <= 100.0) or abs(args.wind) > 30.0:
        raise InputError("--noise must be in [0, 100] and |--wind| <= 30 m/s")
    gust = abs(args.wind) / 4.0 if args.gust is None else args.gust
    if not (math.isfinite(gust) and 0.0 <= gust <= 20.0):
        raise InputError(f"--gust = {gust}: must be in [0, 20]")
    from planning.scenario import load_scenario

    sc = load_scenario(args.scenario)
    n = args.noise
    # with an EKF-like estimator the position / velocity errors are the estimator's
    n_pv = 0.0 if prof.estimator.kind != "truth" else n
    dist = Disturbances(
        wind_mean_enu_mps=(args.wind, 0.0, 0.0),
        gust_std_mps=gust,
        gust_time_constant_s=2.0,
        drag_coeff_n_per_mps=args.drag,
        motor_time_constant_s=0.03,
        mass_error_fraction=args.mass_error,
        pos_noise_std_m=0.01 * n_pv,
        vel_noise_std_mps=0.01 * n_pv,
        att_noise_std_rad=0.0017 * n,
        rate_noise_std_radps=0.005 * n,
        latency_s=args.latency_ms / 1000.0,
    )
    off = np.zeros(3) if args.carrier_origin_offset is None else np.array(args.carrier_origin_offset)
    if args.carrier_origin_offset is None and prof.estimator.kind == "gps":
        # each PX4 EKF sets its own origin at its first fix: the carrier's is where it starts
        p0 = sc.carrier.position_m(0.0)
        off = np.array([float(p0[0]), float(p0[1]), 0.0])
    cfg = MockConfig(
        params=sc.params,
        start_state=np.asarray(sc.start_state, dtype=float),
        carrier=sc.carrier,
        pad_offset_enu_m=np.asarray(sc.pad_offset_m, dtype=float),
        disturbances=dist,
        seed=args.seed,
        hover_thrust_normalized=args.hover_thrust,
        start_on_ground=args.start_on_ground,
        carrier_origin_offset_enu_m=off,
        pad_radius_m=args.pad_radius,
        max_touchdown_speed_mps=args.touchdown_speed,
        carrier_deviation_std_m=args.carrier_error,
        scenario_name=str(sc.name),
        profile=None if prof.vehicle_model == "ideal" and prof.estimator.kind == "truth" else prof,
        noise_scale=n,
    )
    return MockWorld(cfg, log=log)


def run(args: argparse.Namespace) -> int:
    import asyncio

    from mav_link.mock.server import MockServer

    def log(text: str) -> None:
        if not args.quiet or "crash" in text or "STATUSTEXT 2" in text:
            print(text, file=sys.stderr, flush=True)

    world = build_world(args, log)
    tlog = None
    if args.tlog is not None:
        from mav_link.tlog import TlogWriter

        try:
            tlog = TlogWriter(args.tlog)
        except OSError as exc:
            raise InputError(f"--tlog {args.tlog}: {exc.strerror}") from None
    truth = None
    if args.truth_log is not None:
        from pathlib import Path

        from mav_link.mock.truth import TruthRecorder

        folder = Path(args.truth_log).resolve().parent
        if not folder.is_dir():
            raise InputError(f"--truth-log {args.truth_log}: folder {folder} does not exist")
        truth = TruthRecorder()
    own_link = args.carrier_target is not None or args.carrier_bind is not None
    carrier_bind = (args.bind_host, args.carrier_bind or 0) if own_link else None
    gcs_link = args.gcs_target is not None or args.gcs_bind is not None
    gcs_bind = (args.bind_host, args.gcs_bind or 0) if gcs_link else None
    server = MockServer(
        world,
        (args.bind_host, args.bind),
        args.target,
        speed=args.speed,
        duration_s=args.duration,
        log=lambda s: print(s, file=sys.stderr, flush=True),
        tlog=tlog,
        carrier_bind=carrier_bind,
        carrier_target=args.carrier_target,
        gcs_bind=gcs_bind,
        gcs_target=args.gcs_target,
        truth=truth,
    )
    try:
        stats = asyncio.run(server.run())
    except OSError as exc:
        ports = f"{args.bind}" if carrier_bind is None else f"{args.bind} / {carrier_bind[1]}"
        raise InputError(f"cannot bind udp {args.bind_host}:{ports}: {exc.strerror}") from None
    print(f"mock: stopped. {stats.summary()}", file=sys.stderr, flush=True)
    if truth is not None:
        import json

        try:
            with open(args.truth_log, "w") as fh:
                json.dump(truth.document(world), fh)
        except OSError as exc:  # checked at the start; the folder may have gone since
            raise InputError(f"--truth-log {args.truth_log}: {exc.strerror}") from None
    if world.crashed:
        print(f"mock: the lander crashed: {world.crash_reason}", file=sys.stderr, flush=True)
    return 0
