"""``avc-lander campaign``: Monte-Carlo landings over a sampling space, on Dask (issue 14).

Samples ``--runs`` cases (Sobol', ``--seed``), runs each as one closed-loop landing on a Dask
cluster (``--scheduler local`` or ``tcp://HOST:PORT``), streams every outcome into
``OUT/runs.parquet/`` and writes ``summary.json``, plots, ``report.md`` and ``cases/<id>.toml``.
Heavy imports happen inside :func:`run` so that ``--help`` stays fast.
"""

from __future__ import annotations

import argparse
import shlex
import sys
from pathlib import Path

from planning.errors import InputError


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--runs", type=int, default=40, help="number of landings (default 40)")
    parser.add_argument("--seed", type=int, default=0, help="sampling seed: same seed, same runs (default 0)")
    parser.add_argument(
        "--space",
        type=Path,
        default=None,
        metavar="SPACE.toml",
        help="sampling space: a TOML file over the shipped default (companion/campaign/default_space.toml),"
        " or a shipped name: default, envelope (the documented envelope only)",
    )
    parser.add_argument(
        "--profile",
        choices=("px4-sih", "ideal"),
        default="px4-sih",
        help="mock profile: px4-sih (PX4 SIH quadx physics, PX4 loops, land detector; default) or ideal",
    )
    parser.add_argument(
        "--scheduler",
        default="local",
        metavar="local|tcp://HOST:PORT",
        help="local: a LocalCluster on this machine (default); tcp://HOST:PORT: a running dask scheduler",
    )
    parser.add_argument("--workers", type=int, default=2, help="LocalCluster worker processes (default 2)")
    parser.add_argument("--out", type=Path, default=Path("campaign"), metavar="DIR", help="output directory")
    parser.add_argument("--resume", action="store_true", help="keep the runs already in DIR, run the rest")
    parser.add_argument("--list", action="store_true", help="print the sampled cases and exit (runs nothing)")


def run(args: argparse.Namespace) -> int:
    from companion.campaign.report import summarize, write_outputs
    from companion.campaign.runner import check_scheduler, run_campaign, write_meta
    from companion.campaign.space import load_space, sample_cases

    try:
        import distributed  # noqa: F401
        import pyarrow  # noqa: F401
    except ImportError as exc:
        raise InputError(
            f"campaign needs the campaign extra ({exc.name} is missing): pip install -e '.[campaign]'"
        ) from None
    if not 1 <= args.runs <= 1_000_000:
        raise InputError(f"--runs = {args.runs}: must be in [1, 1000000]")
    if not 1 <= args.workers <= 256:
        raise InputError(f"--workers = {args.workers}: must be in [1, 256]")
    check_scheduler(args.scheduler)
    if args.out.exists() and not args.out.is_dir():
        raise InputError(f"--out {args.out}: exists and is not a directory")
    space = load_space(args.space)
    cases = sample_cases(space, args.runs, args.seed, args.profile)
    if args.list:
        for c in cases:
            lat = max(c.command_latency_ms, c.telemetry_latency_ms)
            print(
                f"{c.case_id} {c.carrier_motion:<8} v={c.carrier_speed_nominal_mps:.2f} m/s"
                f" wind={c.wind_speed_mps:.2f} m/s lat={lat:.0f} ms compute x{c.compute_factor:.2f}"
                f" start {c.start_horizontal_m:.2f} m / {c.start_height_m:+.2f} m"
                f" {c.estimate} dropout {c.dropout_s:.2f} s"
            )
        return 0
    meta = {
        "command": "avc-lander campaign " + " ".join(shlex.quote(a) for a in sys.argv[2:]),
        "runs": args.runs,
        "seed": args.seed,
        "space": space.source,
        "profile": args.profile,
        "scheduler": args.scheduler,
        "workers": args.workers,
    }
    write_meta(args.out, meta)
    result = run_campaign(cases, args.out, scheduler=args.scheduler, workers=args.workers, resume=args.resume)
    meta.update(wall_s=result.wall_s, executed=result.executed, workers=result.workers)
    write_meta(args.out, meta)
    pairs = list(result.results.values())
    write_outputs(args.out, pairs, meta)
    s = summarize(pairs)
    inside = s["envelope"]["inside"]
    rate = "n/a" if s["success_rate"] is None else f"{100 * s['success_rate']:.1f} %"
    print(
        f"campaign: {s['runs']} runs: {s['landed']} landed, {s['holding']} holding, {s['aborted']} aborted,"
        f" {s['crashed']} crashed, {s['error']} errors; success {rate}; inside the envelope"
        f" {inside['landed']}/{inside['runs']} landed, {inside['crashed']} crashed;"
        f" {result.executed} run now in {result.wall_s:.0f} s"
    )
    print(f"wrote {args.out}/summary.json, report.md, plots, cases/ ({s['runs'] - s['landed']} case files)")
    return 0 if s["crashed"] == 0 and s["error"] == 0 else 1
