"""``avc-lander sim --case FILE``: replay one campaign case (``DIR/cases/<id>.toml``) exactly.

The case file holds every parameter and the seed, and the run's compute delays are modelled, so
the replay flies the same landing as the campaign did (same outcome, same touchdown point).
"""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path

from companion.campaign.spec import load_case


def replay_case(path: Path, out: Path | None = None) -> int:
    """Run the case, print its outcome; ``out``: RUN.json with the outcome's fields. Exit 0 when landed."""
    from companion.campaign.adapter import run_one

    case = load_case(path)
    o = run_one(case)
    err = "n/a" if not math.isfinite(o.touchdown_error_m) else f"{100 * o.touchdown_error_m:.2f} cm"
    speed = "n/a" if not math.isfinite(o.relative_speed_mps) else f"{o.relative_speed_mps:.3f} m/s"
    print(f"{case.case_id}: {o.outcome}{' (' + o.cause + ')' if o.cause else ''} at t = {o.t_end_s:.3f} s")
    print(f"  touchdown error {err}   relative speed {speed}   max tilt {o.max_tilt_deg:.1f} deg")
    print(f"  replans {o.replans} ({o.replans_failed} rejected/failed)   nmpc fallbacks {o.nmpc_fallbacks}")
    if o.detail:
        print(f"  event: {o.detail}")
    for u in o.unsupported:
        print(f"  not simulated: {u}")
    if out is not None:
        d = dataclasses.asdict(o)
        d = {k: (None if isinstance(v, float) and not math.isfinite(v) else v) for k, v in d.items()}
        out.write_text(json.dumps(d, indent=1))
        print(f"wrote {out}")
    return 0 if o.outcome == "landed" else 1
