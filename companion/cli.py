"""``avc-lander`` command line: one entry point, one module per subcommand.

Each subcommand module exposes ``add_arguments(parser)`` and ``run(args) -> int`` and is imported only
when its command runs, so ``avc-lander --help`` stays fast and a broken optional piece cannot stop
the others.
"""

from __future__ import annotations

import argparse
import importlib
import importlib.util
import sys
from collections.abc import Sequence

from planning.errors import InputError

# name -> (module, one-line help)
COMMANDS: dict[str, tuple[str, str]] = {
    "plan": ("companion.cmd_plan", "plan a landing (LC 3-DoF + SCP 6-DoF) for a scenario"),
    "bench": ("companion.cmd_bench", "measure planner/tracker timings beside the paper's figures"),
    "mock": ("mav_link.mock.cli", "run the PX4-like MAVLink mock (vehicle + carrier) over UDP"),
    "sim": ("companion.cmd_sim", "closed-loop landing in-process: planner + NMPC + simulator"),
    "run": ("companion.cmd_run", "the guidance service: land the vehicle over MAVLink"),
    "demo": ("companion.cmd_demo", "mock + service over loopback UDP: a full landing"),
    "replay": ("companion.cmd_replay", "run the service pipeline on a recorded .tlog"),
    "check": ("companion.cmd_check", "preflight check against a live PX4 (or the mock)"),
    "campaign": ("companion.cmd_campaign", "Monte-Carlo landings over a sampling space, on Dask"),
}


def _available() -> dict[str, tuple[str, str]]:
    out = {}
    for name, (mod, text) in COMMANDS.items():
        if importlib.util.find_spec(mod) is not None:
            out[name] = (mod, text)
    return out


def build_parser() -> tuple[argparse.ArgumentParser, dict[str, str]]:
    parser = argparse.ArgumentParser(
        prog="avc-lander",
        description="Land a PX4 quadrotor on a static or moving aerial vehicle carrier.",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    modules: dict[str, str] = {}
    for name, (mod, text) in _available().items():
        p = sub.add_parser(name, help=text, description=text)
        importlib.import_module(mod).add_arguments(p)
        modules[name] = mod
    return parser, modules


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    parser, modules = build_parser()
    args = parser.parse_args(argv)
    if not args.command:
        parser.print_help()
        return 2
    try:
        rc: int = importlib.import_module(modules[args.command]).run(args)
    except InputError as exc:
        print(f"avc-lander {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"avc-lander {args.command}: interrupted", file=sys.stderr)
        return 130
    return rc


if __name__ == "__main__":
    sys.exit(main())
