"""Where the tracking error is: one landing in virtual time (``avc-lander sim``'s pipeline: the
guidance core against the mock's world), the true position against the reference the tracker
flies at the same instant, split along / across the reference's horizontal velocity and vertical,
per phase (SCP approach, terminal descent) and per half second.

    .venv/bin/python bench/bench_tracking_error.py [--scenario paper-4] [--seed 0]
        [--profile px4-sih] [--estimator auto] [--wind 0] [--position-weight-scale 1]
        [--compute-s 0.06] [--out TRACKING_ERROR.json]

Why: the RMSE alone says how much, not where or why; a steady "behind along the track" is a lag,
"above while braking a climb" a thrust floor. Frames: ENU metres, cm in the printout.
``--position-weight-scale`` multiplies the NMPC's position weights (an experiment, not a setting
the service has). The planner answers after a fixed modelled compute time (reproducible runs).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
from pathlib import Path
from typing import Any

import numpy as np


@dataclasses.dataclass(frozen=True)
class Sample:
    """One control tick's truth against the reference (ENU, m, m/s)."""

    t_s: float
    terminal: bool
    pos_err_m: tuple[float, float, float]
    ref_vel_mps: tuple[float, float, float]
    height_above_pad_m: float


def fly(args: argparse.Namespace) -> tuple[list[Sample], dict[str, Any]]:
    import tracking.nmpc as nmpc_mod
    from companion.config import load_config
    from companion.virtual import VirtualFlight, mock_world
    from mav_link.mock.profile import load_profile

    if args.position_weight_scale != 1.0:
        base = nmpc_mod.NmpcConfig

        def scaled(**kw: Any) -> Any:
            c = base(**kw)
            return dataclasses.replace(
                c, weight_pos=tuple(w * args.position_weight_scale for w in c.weight_pos)
            )

        nmpc_mod.NmpcConfig = scaled  # type: ignore[misc,assignment]
    cfg = dataclasses.replace(load_config(None), scenario=args.scenario)
    prof = load_profile(args.profile)  # the service configured for the vehicle the mock flies
    vehicle = dataclasses.replace(cfg.vehicle, attitude_p_gain=prof.attitude_p_gain)
    if prof.service_airframe:
        vehicle = dataclasses.replace(vehicle, airframe=prof.service_airframe)
    cfg = dataclasses.replace(cfg, vehicle=vehicle)
    mock_args = ["--scenario", args.scenario, "--profile", args.profile, "--estimator", args.estimator]
    world = mock_world([*mock_args, "--seed", str(args.seed), "--wind", str(args.wind)])
    vf = VirtualFlight(cfg, world, compute_s=args.compute_s)
    samples: list[Sample] = []
    tick = vf._tick

    def logged_tick() -> None:
        n = len(vf.sq_err_true)
        tick()
        if len(vf.sq_err_true) > n:  # the core measured tracking at this tick
            ref = vf.core.tracker.reference_at(vf.t)
            x = world.vehicle.true_state
            pad = world.carrier.pad_position_m(vf.t)
            e = x[0:3] - ref[0:3]
            samples.append(
                Sample(
                    vf.t,
                    vf.core.terminal,
                    (float(e[0]), float(e[1]), float(e[2])),
                    (float(ref[3]), float(ref[4]), float(ref[5])),
                    float(x[2] - pad[2]),
                )
            )

    vf._tick = logged_tick  # type: ignore[method-assign]
    report = vf.run(args.max_time)
    return samples, report


def split(samples: list[Sample]) -> dict[str, Any]:
    """RMS and the along / across / vertical means and stds (m) of ``samples``."""
    if not samples:
        return {"n": 0}
    e = np.array([s.pos_err_m for s in samples])
    v = np.array([s.ref_vel_mps for s in samples])[:, 0:2]
    speed = np.linalg.norm(v, axis=1, keepdims=True)
    u = v / np.where(speed < 1e-3, 1.0, speed)  # below 1 mm/s: no track direction (counts as x)
    u[speed[:, 0] < 1e-3] = [1.0, 0.0]
    along = np.sum(e[:, 0:2] * u, axis=1)
    across = e[:, 1] * u[:, 0] - e[:, 0] * u[:, 1]
    return {
        "n": len(samples),
        "rms_m": float(math.sqrt(np.mean(np.sum(e**2, axis=1)))),
        "along_mean_m": float(along.mean()),
        "along_std_m": float(along.std()),
        "across_mean_m": float(across.mean()),
        "across_std_m": float(across.std()),
        "vertical_mean_m": float(e[:, 2].mean()),
        "vertical_std_m": float(e[:, 2].std()),
    }


def _line(name: str, d: dict[str, Any]) -> str:
    if d["n"] == 0:
        return f"{name:9s} n 0"
    c = {k: 100.0 * v for k, v in d.items() if k.endswith("_m")}
    return (
        f"{name:9s} n {d['n']:4d}  RMS {c['rms_m']:4.1f} cm | along {c['along_mean_m']:+5.1f} "
        f"(std {c['along_std_m']:3.1f}) across {c['across_mean_m']:+5.1f} (std {c['across_std_m']:3.1f}) "
        f"vertical {c['vertical_mean_m']:+5.1f} (std {c['vertical_std_m']:3.1f})"
    )


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--scenario", default="paper-4")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--profile", default="px4-sih")
    ap.add_argument("--estimator", default="auto", choices=["auto", "profile", "truth", "gps", "vision"])
    ap.add_argument("--wind", type=float, default=0.0, help="mean wind east, m/s")
    ap.add_argument("--position-weight-scale", type=float, default=1.0)
    ap.add_argument("--compute-s", type=float, default=0.06, help="modelled planner compute time, s")
    ap.add_argument("--max-time", type=float, default=60.0, help="s of virtual time")
    ap.add_argument("--out", type=Path, default=None, help="write the figures as JSON here")
    args = ap.parse_args(argv)
    if not args.position_weight_scale > 0.0:
        ap.error("--position-weight-scale must be > 0")
    samples, report = fly(args)
    phases = {
        "all": split(samples),
        "approach": split([s for s in samples if not s.terminal]),
        "terminal": split([s for s in samples if s.terminal]),
    }
    print(
        f"{args.scenario} seed {args.seed} {args.profile} (estimator {args.estimator}, wind {args.wind} m/s, "
        f"position weights x{args.position_weight_scale}): final {report['final_state']}, "
        f"landing {report['duration_s']:.1f} s"
    )
    for name, d in phases.items():
        print(_line(name, d))
    bins: list[dict[str, Any]] = []
    if samples:
        t0 = samples[0].t_s
        print("per half second (from the first tracked tick; T = terminal descent):")
        for k in range(int((samples[-1].t_s - t0) / 0.5) + 1):
            part = [s for s in samples if k * 0.5 <= s.t_s - t0 < (k + 1) * 0.5]
            if not part:
                continue
            d = split(part)
            d["t_from_s"] = 0.5 * k
            d["terminal"] = all(s.terminal for s in part)
            d["height_above_pad_m"] = float(np.mean([s.height_above_pad_m for s in part]))
            d["ref_speed_mps"] = float(np.mean([np.linalg.norm(s.ref_vel_mps) for s in part]))
            bins.append(d)
            tag = "T" if d["terminal"] else " "
            head = f"  {0.5 * k:4.1f} s {tag} h {d['height_above_pad_m']:5.2f} m"
            print(f"{head} |v_ref| {d['ref_speed_mps']:4.2f}  {_line('', d).strip()}")
    if args.out is not None:
        args.out.write_text(
            json.dumps(
                {"args": {k: str(v) for k, v in vars(args).items()}, "phases": phases, "bins": bins}, indent=1
            )
        )
        print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
