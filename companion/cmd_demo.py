"""``avc-lander demo``: the mock and the service as separate processes over loopback UDP; a landing.

Starts ``avc-lander run --auto-start`` and, once its planner is ready (its ``--ready-file``),
``avc-lander mock`` (simulated PX4 + carrier) on free loopback ports: the landing then begins with
the mock's carrier where ``avc-lander sim`` has it (``companion.launcher``). It shows the
service's live status, prints the summary, writes the flight plot and the report (with the
mock's truth: the tracking against the true position, ``mock --truth-log``), and cleans up every
process it started (also on Ctrl-C). Light at import time.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from companion.launcher import free_udp_port, mock_argv, service_argv, start_service_then_mock, stop_process
from mav_link.mock.defaults import DEFAULT_ESTIMATOR, DEFAULT_PROFILE, ESTIMATOR_CHOICES

__all__ = ["add_arguments", "free_udp_port", "plot_flight", "run", "stop_process"]


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "scenario", nargs="?", default="paper-4", help="scenario (default paper-4: moving carrier)"
    )
    parser.add_argument(
        "--report", default="REPORT.json", metavar="REPORT.json", help="report (default REPORT.json)"
    )
    parser.add_argument(
        "--plot", default="FLIGHT.png", metavar="FLIGHT.png", help="flight plot (default FLIGHT.png)"
    )
    parser.add_argument("--seed", type=int, default=0, help="mock seed (gusts, sensor noise)")
    parser.add_argument(
        "--profile",
        default=DEFAULT_PROFILE,
        metavar="NAME|PATH",
        help=f"mock profile (default {DEFAULT_PROFILE}: PX4 SIH's physics, PX4's loops, EKF errors and "
        "land detector; ideal: the v0.1 mock), as for mock",
    )
    parser.add_argument(
        "--estimator",
        default=DEFAULT_ESTIMATOR,
        choices=ESTIMATOR_CHOICES,
        help="the mock's state estimate, as for mock (default auto: mocap-grade vision, one shared "
        "frame, for px4-sih; gps: independent EKFs per vehicle, with which the service refuses the "
        "terminal descent)",
    )
    parser.add_argument(
        "--airframe",
        default=None,
        metavar="NAME|PATH",
        help="the vehicle the service models (default: the profile's service_airframe, e.g. "
        "px4-sih-quadx for px4-sih; the scenario's vehicle for ideal)",
    )
    parser.add_argument("--wind", type=float, default=0.0, metavar="M/S", help="mock mean wind (m/s)")
    parser.add_argument("--tlog", default=None, metavar="FILE", help="record the service's MAVLink traffic")
    parser.add_argument(
        "--config", default=None, metavar="FILE", help="the service's config file (TOML), as for run"
    )
    parser.add_argument(
        "--timeout", type=float, default=90.0, metavar="S", help="give up after S s (default 90)"
    )
    parser.add_argument(
        "--gcs-target",
        default=None,
        metavar="HOST:PORT",
        help="the mock's GCS link sends here, as PX4 SITL's does (QGroundControl: 127.0.0.1:14550): "
        "the lander's HEARTBEAT and the service's STATUSTEXT / NAMED_VALUE_FLOAT forwarded",
    )
    parser.add_argument(
        "--workdir",
        default=None,
        metavar="DIR",
        help="keep the mock's log and truth, the service's trace and its ready file in DIR (default: a "
        "temporary folder, removed after a landing and kept otherwise)",
    )


def run(args: argparse.Namespace) -> int:
    from planning.errors import InputError
    from planning.scenario import load_scenario

    sc = load_scenario(args.scenario)  # fail early (InputError) on a bad name
    from mav_link.mock.profile import load_profile

    prof = load_profile(args.profile)  # likewise for the mock's profile
    airframe = prof.service_airframe if args.airframe is None else args.airframe
    if airframe:
        from planning.scenario import load_airframe

        load_airframe(airframe)
    if args.config:
        from companion.config import load_config

        load_config(args.config)  # fail early (InputError naming the field) on a bad config
    from companion.cmd_run import check_output_path

    for option, path in (("--report", args.report), ("--plot", args.plot), ("--tlog", args.tlog)):
        check_output_path(option, path)
    gcs: list[str] = []
    if args.gcs_target is not None:
        from mav_link.mock.cli import host_port

        try:
            host_port(args.gcs_target)
        except argparse.ArgumentTypeError as exc:
            raise InputError(f"--gcs-target {args.gcs_target}: {exc}") from None
        gcs = ["--gcs-target", args.gcs_target]
    svc_port = free_udp_port()
    mock_port = free_udp_port()
    keep = args.workdir is not None
    if keep:
        workdir = Path(args.workdir)
        try:
            workdir.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise InputError(f"--workdir {workdir}: {exc.strerror or exc}") from None
    else:
        workdir = Path(tempfile.mkdtemp(prefix="avc-demo-"))
    trace = workdir / "TRACE.json"
    truth_log = workdir / "TRUTH.json"  # the mock's truth, written as it stops
    for stale in (trace, truth_log):  # a kept folder's last run: never read as this one's
        stale.unlink(missing_ok=True)
    report = Path(args.report)
    mock_log = workdir / "mock.log"
    print(
        f"avc-lander demo: scenario {sc.name} ({sc.description}); mock on 127.0.0.1:{mock_port}, "
        f"service on 127.0.0.1:{svc_port}",
        flush=True,
    )
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    procs: list[subprocess.Popen[Any]] = []
    t0 = time.monotonic()
    try:
        # the service first; the mock once the service can plan (its ready file): the mock's world
        # then begins as `avc-lander sim`'s does, with the planner ready, so the carrier is where
        # the sim has it when the landing starts (started together, the mock's carrier ran on by
        # the service's start-up, 2-4 s, and a circling carrier was met somewhere else each run)
        extra = ["--trace", str(trace)] + (["--tlog", args.tlog] if args.tlog else [])
        extra += ["--config", args.config] if args.config else []
        extra += ["--airframe", airframe] if airframe else []
        extra += ["--attitude-p-gain", f"{prof.attitude_p_gain:g}"]  # the mock's MC_ROLL_P
        mock_cmd = mock_argv(
            args.scenario,
            svc_port,
            mock_port,
            "--seed",
            str(args.seed),
            "--wind",
            str(args.wind),
            "--profile",
            args.profile,
            "--estimator",
            args.estimator,
            "--truth-log",
            str(truth_log),
            *gcs,
        )
        svc_cmd = service_argv(args.scenario, svc_port, str(report), args.timeout, *extra)
        with open(mock_log, "w") as mlog:  # the service inherits the terminal: live status
            service, mock = start_service_then_mock(
                svc_cmd,
                mock_cmd,
                workdir / "READY.json",
                env=env,
                mock_out=mlog,
                ready_timeout_s=args.timeout,
            )
            procs += [service] + ([mock] if mock is not None else [])
            rc = service.wait()
    except KeyboardInterrupt:
        print("\navc-lander demo: interrupted, stopping the service and the mock", file=sys.stderr)
        rc = 130
    finally:
        for p in reversed(procs):
            stop_process(p)
    wall = time.monotonic() - t0
    if not report.is_file():
        tail = mock_log.read_text(errors="replace")[-2000:] if mock_log.is_file() else ""
        raise InputError(f"the service wrote no report (exit {rc}); mock log tail:\n{tail}")
    rep = json.loads(report.read_text())
    if trace.is_file() and truth_log.is_file():  # the mock's truth beside the service's report
        from companion.status import truth_block, truth_line, write_json

        rep["truth"] = truth_block(json.loads(trace.read_text()), json.loads(truth_log.read_text()))
        write_json(report, rep)
        print(truth_line(rep["truth"]))
    from companion.plots import PLOT_EXTRA_HINT, matplotlib_available

    if not matplotlib_available():
        print(f"avc-lander demo: {args.plot} not written: {PLOT_EXTRA_HINT}", file=sys.stderr)
    elif trace.is_file():
        try:
            plot_flight(json.loads(trace.read_text()), rep, Path(args.plot), sc.name)
            print(f"plot: {args.plot}")
        except Exception as exc:  # a plot must not hide the flight's result
            print(f"avc-lander demo: plot failed: {type(exc).__name__}: {exc}", file=sys.stderr)
    print(f"report: {report}  (demo wall time {wall:.1f} s)")
    landed = rep.get("final_state") == "landed"
    if keep:
        print(f"avc-lander demo: the mock's log and truth, the trace and the ready file are in {workdir}")
    elif landed:
        import shutil

        shutil.rmtree(workdir, ignore_errors=True)
    else:  # what the mock saw is kept for whoever looks into it
        print(f"avc-lander demo: not landed; the mock's log and the trace are kept in {workdir}")
    return 0 if landed else 1


def plot_flight(trace: dict[str, Any], report: dict[str, Any], path: Path, title: str) -> None:
    """3-D flown vs planned path with the carrier's path, and height/error over time."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    t = np.asarray(trace["t_s"], dtype=float)
    pos = np.asarray(trace["pos_enu_m"], dtype=float)
    ref = np.asarray(trace["ref_enu_m"], dtype=float)
    car = np.asarray(
        [[np.nan if v is None else v for v in row] for row in trace["carrier_enu_m"]], dtype=float
    )
    states = trace["state"]
    engaged = np.array([s in ("APPROACH", "DESCEND", "TOUCHDOWN", "GO_AROUND", "DISARM") for s in states])
    if not engaged.any():
        engaged[:] = True
    i0 = max(int(np.argmax(engaged)) - 10, 0)
    sl = slice(i0, None)
    fig = plt.figure(figsize=(14, 5.5))
    ax = fig.add_subplot(1, 2, 1, projection="3d")
    ax.plot(pos[sl, 0], pos[sl, 1], pos[sl, 2], "b-", label="flown (telemetry)")
    ax.plot(ref[sl, 0], ref[sl, 1], ref[sl, 2], "r--", label="planned (tracked reference)")
    ax.plot(car[sl, 0], car[sl, 1], car[sl, 2], "g-", label="carrier pad (estimated)")
    ax.scatter(*pos[-1], color="b", marker="o")
    ax.set_xlabel("E (m)")
    ax.set_ylabel("N (m)")
    ax.set_zlabel("U (m)")
    ax.legend(loc="upper left", fontsize=8)
    ax.set_title(f"{title}: {report.get('final_state')}")
    ax2 = fig.add_subplot(2, 2, 2)
    ax2.plot(t[sl], pos[sl, 2] - car[sl, 2], "b-", label="height above pad")
    ax2.plot(t[sl], ref[sl, 2] - car[sl, 2], "r--", label="planned")
    ax2.set_ylabel("m")
    ax2.legend(fontsize=8)
    ax2.grid(True)
    ax3 = fig.add_subplot(2, 2, 4)
    flying = np.array([s in ("APPROACH", "DESCEND", "GO_AROUND", "READY") for s in states])
    err = np.where(flying, np.linalg.norm(pos - ref, axis=1), np.nan)  # on the pad there is no plan
    ax3.plot(t[sl], err[sl], "k-", label="|flown - planned|")
    ax3.plot(
        t[sl], np.linalg.norm(pos[sl, 0:2] - car[sl, 0:2], axis=1), "g-", label="horizontal distance to pad"
    )
    ax3.set_xlabel("service time (s)")
    ax3.set_ylabel("m")
    ax3.legend(fontsize=8)
    ax3.grid(True)
    te = report.get("touchdown_error_m")
    ts = report.get("touchdown_relative_speed_mps")
    fig.suptitle(
        f"touchdown error {te if te is None else round(te, 3)} m, relative speed "
        f"{ts if ts is None else round(ts, 2)} m/s, tracking RMSE "
        f"{rm if (rm := report.get('tracking_rmse_m')) is None else round(rm, 3)} m"
    )
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
