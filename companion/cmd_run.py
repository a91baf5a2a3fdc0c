"""``avc-lander run``: the guidance service (lands the vehicle on the carrier over MAVLink).

Light at import time (``--help`` imports every command module): the service is imported in run().
"""

from __future__ import annotations

import argparse
import math
import os
from pathlib import Path

from planning.errors import InputError


def _positive(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: expected seconds") from None
    if not (math.isfinite(v) and v > 0):
        raise argparse.ArgumentTypeError(f"{text!r}: must be > 0")
    return v


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--connect",
        default="udpin://0.0.0.0:14540",
        help="vehicle link: udpin://HOST:PORT (listen, PX4 SITL style), udpout://HOST:PORT, "
        "serial:///dev/ttyACM0:921600 (default udpin://0.0.0.0:14540)",
    )
    parser.add_argument(
        "--carrier-connect",
        default=None,
        metavar="URL",
        help="the carrier on a link of its own (default: on the vehicle's link)",
    )
    parser.add_argument(
        "--carrier-sysid",
        type=int,
        default=None,
        help="carrier MAVLink system id (default 2, or the config's)",
    )
    parser.add_argument(
        "--config", default=None, metavar="FILE", help="service config (TOML); defaults fly the mock"
    )
    parser.add_argument(
        "--scenario", default=None, help="scenario for vehicle/landing parameters (overrides the config's)"
    )
    parser.add_argument(
        "--airframe",
        default=None,
        metavar="NAME|PATH",
        help="the vehicle the service models (overrides the config's vehicle.airframe; e.g. px4-sih-quadx)",
    )
    parser.add_argument(
        "--attitude-p-gain",
        type=float,
        default=None,
        metavar="G",
        help="PX4's MC_ROLL_P / MC_PITCH_P (overrides the config's vehicle.attitude_p_gain)",
    )
    parser.add_argument(
        "--auto-start",
        action="store_true",
        help="arm and switch to OFFBOARD ourselves (demo, tests); without it the landing starts "
        "when the pilot switches PX4 to OFFBOARD",
    )
    parser.add_argument("--report", default=None, metavar="REPORT.json", help="write the run report here")
    parser.add_argument("--tlog", default=None, metavar="FILE", help="record all MAVLink traffic to a .tlog")
    parser.add_argument(
        "--trace",
        default=None,
        metavar="TRACE.json",
        help="write the flown/planned/carrier paths (for plots)",
    )
    parser.add_argument(
        "--ready-file",
        default=None,
        metavar="FILE",
        help="write FILE (JSON) once the planner is built and warm: a launcher's cue to start the "
        "vehicle's simulator (the demo does)",
    )
    parser.add_argument(
        "--signing-key",
        default=None,
        metavar="FILE",
        help="MAVLink 2 signing key file (overrides the config)",
    )
    parser.add_argument(
        "--timeout", type=_positive, default=None, metavar="S", help="give up after S seconds"
    )
    parser.add_argument("--quiet", action="store_true", help="no status line or log lines")


def run(args: argparse.Namespace) -> int:
    import asyncio
    import dataclasses
    import faulthandler
    import signal
    import sys

    faulthandler.register(signal.SIGUSR1)  # `kill -USR1 PID` dumps every thread's stack (diagnosis)

    from companion.config import check_override, load_config
    from companion.service import RunOptions, run_service

    cfg = load_config(args.config)
    if args.scenario is not None:
        from planning.scenario import load_scenario

        load_scenario(args.scenario)  # InputError now rather than in the worker
        cfg = dataclasses.replace(cfg, scenario=args.scenario)
    if args.airframe is not None:
        from planning.scenario import load_airframe

        load_airframe(args.airframe)  # InputError now rather than in the worker
        cfg = dataclasses.replace(cfg, vehicle=dataclasses.replace(cfg.vehicle, airframe=args.airframe))
    if args.attitude_p_gain is not None:
        check_override("--attitude-p-gain", "vehicle", "attitude_p_gain", args.attitude_p_gain)
        cfg = dataclasses.replace(
            cfg, vehicle=dataclasses.replace(cfg.vehicle, attitude_p_gain=args.attitude_p_gain)
        )
    if args.carrier_sysid is not None:
        check_override("--carrier-sysid", "carrier", "system_id", args.carrier_sysid)
        if args.carrier_sysid == cfg.vehicle.system_id:
            raise InputError(
                f"--carrier-sysid {args.carrier_sysid}: must differ from the vehicle's system id"
            )
        cfg = dataclasses.replace(cfg, carrier=dataclasses.replace(cfg.carrier, system_id=args.carrier_sysid))
    for option, path in (
        ("--report", args.report),
        ("--tlog", args.tlog),
        ("--trace", args.trace),
        ("--ready-file", args.ready_file),
    ):
        check_output_path(option, path)
    opts = RunOptions(
        connect=args.connect,
        carrier_connect=args.carrier_connect,
        auto_start=args.auto_start,
        report_path=args.report,
        tlog_path=args.tlog,
        trace_path=args.trace,
        timeout_s=args.timeout,
        signing_key_path=args.signing_key,
        quiet=args.quiet,
        ready_file=args.ready_file,
    )
    report = asyncio.run(run_service(cfg, opts))
    print(summary_line(report), file=sys.stderr if args.quiet else sys.stdout)
    return 0 if succeeded(report) else 1


def succeeded(r: dict) -> bool:
    """The run did what was asked: landed, or (``mission.rehearsal_clearance_m`` > 0) rehearsed."""
    return r.get("final_state") == ("rehearsed" if r.get("rehearsal") else "landed")


def summary_line(r: dict) -> str:
    def f(v: object, fmt: str) -> str:
        return format(v, fmt) if isinstance(v, int | float) else "-"

    lat = r.get("latency_ms", {})
    rp = r.get("replan_ms", {})
    wr = r.get("warm_replan_ms") or {}
    nm = r.get("nmpc_ms", {})
    rh = r.get("rehearsal")
    held = (
        f"station keeping RMS {f(rh.get('rms_m'), '.3f')} m over {rh.get('samples')} ticks "
        f"{rh.get('clearance_m')} m above the pad; "
        if rh
        else ""
    )
    return (
        f"final state: {r['final_state']}; {held}touchdown error {f(r.get('touchdown_error_m'), '.3f')} m, "
        f"relative speed {f(r.get('touchdown_relative_speed_mps'), '.2f')} m/s; tracking RMSE "
        f"{f(r.get('tracking_rmse_m'), '.3f')} m; replans {r.get('replans')} "
        f"({f(r.get('replan_rate_hz'), '.1f')} Hz over {f(r.get('replan_active_s'), '.1f')} s, p50 "
        f"{f(rp.get('p50'), '.0f')} ms, warm p50/p99 {f(wr.get('p50'), '.0f')}/{f(wr.get('p99'), '.0f')} ms; "
        f"terminal re-aims {f(r.get('terminal_reaim_hz'), '.1f')} Hz); "
        f"setpoints "
        f"{f(r.get('setpoint_rate_hz'), '.0f')} Hz, NMPC p50 {f(nm.get('p50'), '.2f')} ms, latency p50/p99 "
        f"{f(lat.get('p50'), '.1f')}/{f(lat.get('p99'), '.1f')} ms; failsafes {len(r.get('failsafes', []))}; "
        f"malformed {r.get('malformed_messages')}"
    )


def check_output_path(option: str, path: str | None) -> None:
    """An output file's folder must exist and be writable before the flight, not at its end (a
    report that cannot be written loses the flight's record). InputError names the option."""
    if path is None:
        return
    p = Path(path)
    folder = p.parent
    if p.is_dir():
        raise InputError(f"{option} {path}: is a folder, not a file")
    if not folder.is_dir():
        raise InputError(f"{option} {path}: folder {folder} does not exist")
    if not os.access(folder, os.W_OK):
        raise InputError(f"{option} {path}: folder {folder} is not writable")
