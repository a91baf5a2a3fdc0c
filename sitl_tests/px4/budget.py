"""Error budget of a recorded PX4 SIH flight: PX4 EKF2's estimates against SIH's truth, and a
rehearsal's station keeping split into what each estimate and the tracking add.

Why: the rehearsal on genuine PX4 reads 0.08-0.14 m RMS on truth against the suite's 0.10, and
the mock's ``px4-sih-ekf`` profile reproduces the total but not its parts (this tool on the
recordings of 2026-12-24: genuine PX4 has a systematic part, the lander 3-6 cm behind the carrier
along its track and 3-6 cm above the point, and its EKF2's position and velocity errors are
coupled, d(position error)/dt correlating 0.5-0.7 with the velocity error, where the mock draws
them independently). A tuning that the mock rewards can be wrong on PX4 (ignoring PX4's velocity
halved the mock's station keeping and made the velocity estimate worse on the recording), so
changes are judged on recordings: this module's figures are what to compare.

Input: a run folder as ``harness.py`` and the PX4 suite write it (``service.tlog``,
``truth.csv``, ``REPORT.json``, ``trace.json``) or the copies in ``sitl_tests/data``
(``px4_sih_rehearsal*``). Usage::

    .venv/bin/python sitl_tests/px4/budget.py RUNDIR
    .venv/bin/python sitl_tests/px4/budget.py --prefix sitl_tests/data/px4_sih_rehearsal

Frames: truth.csv is NED (m, m/s, relative to the lander's home); everything here is ENU z-up,
converted by :mod:`mav_link.frames`. Times: truth's unix stamps are the harness's receive times;
PX4's samples are placed at their ``time_boot_ms`` on the tlog's clock (the lower envelope of
receive - boot, as the service's carrier estimator does), and the truth is shifted by the lag that
best aligns the two (PX4's stamps and the harness's receive differ by tens of ms).
"""

from __future__ import annotations

import argparse
import csv
import json
import sys
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

_ROOT = Path(__file__).resolve().parents[2]
if str(_ROOT) not in sys.path:  # run as a script from anywhere
    sys.path.insert(0, str(_ROOT))

from mav_link.frames import ned_to_enu  # noqa: E402

FloatArray = Any  # numpy arrays (this is a test tool; planning.model.FloatArray is the product's)

LANDER, CARRIER = 1, 2
VEHICLE_NAME = {LANDER: "lander", CARRIER: "carrier"}
SHIFT_SEARCH_S = (-0.2, 0.2, 0.005)  # truth time shifts tried (start, stop, step)
REHEARSAL_SETTLE_S = 1.0  # as the suite: the hold less its first second
CLEARANCE_M = 0.5
HOLD_WINDOW_S = (4.5, 0.5)  # PX4's own hold: from this long before OFFBOARD to this long before
HOVER_MAX_MPS = 0.2  # ... counted only while the lander hovers (median speed below this)


@dataclass(frozen=True)
class Truth:
    """SIH truth of one vehicle: (K,) unix s, (K, 3) ENU m, (K, 3) ENU m/s."""

    t_unix_s: FloatArray
    pos_enu_m: FloatArray
    vel_enu_mps: FloatArray

    def at(self, t_unix_s: FloatArray) -> tuple[FloatArray, FloatArray]:
        """Position and velocity linearly interpolated at the times (K,)."""
        p = np.stack([np.interp(t_unix_s, self.t_unix_s, self.pos_enu_m[:, k]) for k in range(3)], 1)
        v = np.stack([np.interp(t_unix_s, self.t_unix_s, self.vel_enu_mps[:, k]) for k in range(3)], 1)
        return p, v


def load_truth(path: Path) -> dict[str, Truth]:
    """truth.csv (the harness's: t_unix_s, vehicle, n/e/d m, vn/ve/vd m/s) per vehicle name."""
    rows: dict[str, list[list[float]]] = {}
    with path.open() as f:
        for r in csv.DictReader(f):
            vals = [float(r[k]) for k in ("t_unix_s", "n_m", "e_m", "d_m", "vn_mps", "ve_mps", "vd_mps")]
            rows.setdefault(r["vehicle"], []).append(vals)
    out = {}
    for name, rr in rows.items():
        a = np.array(rr)
        out[name] = Truth(a[:, 0], ned_to_enu(a[:, 1:4].T).T, ned_to_enu(a[:, 4:7].T).T)
    return out


@dataclass(frozen=True)
class Samples:
    """PX4's LOCAL_POSITION_NED of one system: (K,) sample time on the tlog's clock (unix s),
    (K, 3) ENU position m and velocity m/s."""

    t_s: FloatArray
    pos_enu_m: FloatArray
    vel_enu_mps: FloatArray


def load_local_position(tlog: Path, system_id: int) -> Samples:
    """The system's LOCAL_POSITION_NED from a tlog, each placed at its ``time_boot_ms`` mapped by the
    lower envelope of receive - boot (a sample is never received before it was taken)."""
    from pymavlink import mavutil

    m = mavutil.mavlink_connection(str(tlog), dialect="common")
    rec: list[tuple[float, float, tuple[float, ...]]] = []
    try:
        while True:
            msg = m.recv_match(type="LOCAL_POSITION_NED", blocking=False)
            if msg is None:
                break
            if msg.get_srcSystem() == system_id:
                ned = (msg.x, msg.y, msg.z, msg.vx, msg.vy, msg.vz)
                rec.append((msg._timestamp, msg.time_boot_ms * 1e-3, ned))
    finally:
        m.close()
    if not rec:
        raise ValueError(f"{tlog}: no LOCAL_POSITION_NED from system {system_id}")
    recv = np.array([r[0] for r in rec])
    boot = np.array([r[1] for r in rec])
    ned = np.array([r[2] for r in rec])
    t = boot + float(np.min(recv - boot))
    return Samples(t, ned_to_enu(ned[:, 0:3].T).T, ned_to_enu(ned[:, 3:6].T).T)


@dataclass(frozen=True)
class EstimateErrors:
    """PX4's estimate minus SIH's truth over a window (horizontal axes unless said).

    ``shift_s``: truth's time shift that minimises the position error (truth at t + shift);
    ``pos_rms_m`` / ``vel_rms_mps``: (east, north, up) RMS about the mean for position (the
    frames' constant offset left out), plain RMS for velocity; ``vel_1s_rms_mps``: horizontal
    velocity error averaged over 1 s windows (what a position loop feels); ``coupling``: per
    horizontal axis, the correlation of d(position error)/dt with the velocity error (both over
    0.16 s): 1 when the position error is the velocity error integrated (an estimate consistent in
    itself, as an EKF's is), 0 when the two are independent."""

    samples: int
    shift_s: float
    pos_rms_m: tuple[float, float, float]
    vel_rms_mps: tuple[float, float, float]
    vel_1s_rms_mps: float
    coupling: tuple[float, float]


def estimate_errors(samples: Samples, truth: Truth, t_from_s: float, t_to_s: float) -> EstimateErrors:
    """:class:`EstimateErrors` of the samples in [t_from_s, t_to_s] (the tlog's clock)."""
    sel = (samples.t_s >= t_from_s) & (samples.t_s <= t_to_s)
    t, p, v = samples.t_s[sel], samples.pos_enu_m[sel], samples.vel_enu_mps[sel]
    if len(t) < 20:
        raise ValueError(f"{len(t)} samples in the window: too few")

    def pos_err(shift: float) -> FloatArray:
        e = p - truth.at(t + shift)[0]
        return e - e.mean(axis=0)

    shifts = np.arange(*SHIFT_SEARCH_S)
    cost = [float(np.mean(np.sum(pos_err(s)[:, 0:2] ** 2, axis=1))) for s in shifts]
    shift = float(shifts[int(np.argmin(cost))])
    tp, tv = truth.at(t + shift)
    ep = p - tp
    ev = v - tv
    dt = float(np.median(np.diff(t)))
    w = max(1, round(0.16 / dt))
    ker = np.ones(w) / w
    coupling = []
    for k in range(2):
        d = np.gradient(ep[:, k], t)
        a, b = np.convolve(d, ker, "valid"), np.convolve(ev[:, k], ker, "valid")
        coupling.append(float(np.corrcoef(a, b)[0, 1]))
    n1 = max(1, round(1.0 / dt))
    avg = np.stack([np.convolve(ev[:, k] - ev[:, k].mean(), np.ones(n1) / n1, "valid") for k in range(2)], 1)
    pr = np.sqrt(np.mean((ep - ep.mean(axis=0)) ** 2, axis=0))
    vr = np.sqrt(np.mean(ev**2, axis=0))
    return EstimateErrors(
        samples=len(t),
        shift_s=shift,
        pos_rms_m=(float(pr[0]), float(pr[1]), float(pr[2])),
        vel_rms_mps=(float(vr[0]), float(vr[1]), float(vr[2])),
        vel_1s_rms_mps=float(np.sqrt(np.mean(np.sum(avg**2, axis=1)))),
        coupling=(coupling[0], coupling[1]),
    )


@dataclass(frozen=True)
class Term:
    """One term of the station-keeping error (m): mean and std along the carrier's track, across
    it (to its left) and up, and its 3-D RMS."""

    along_mean: float
    along_std: float
    cross_mean: float
    cross_std: float
    up_mean: float
    up_std: float
    rms: float


def _term(x: FloatArray, along: FloatArray) -> Term:
    left = np.stack([-along[:, 1], along[:, 0]], axis=1)
    a = np.sum(x[:, 0:2] * along, axis=1)
    c = np.sum(x[:, 0:2] * left, axis=1)
    u = x[:, 2]
    return Term(
        float(a.mean()),
        float(a.std()),
        float(c.mean()),
        float(c.std()),
        float(u.mean()),
        float(u.std()),
        float(np.sqrt(np.mean(np.sum(x**2, axis=1)))),
    )


@dataclass(frozen=True)
class RehearsalBudget:
    """The rehearsal's hold (less its first second) on truth, split as
    ``truth = lander_estimate + tracking + reference + carrier_estimate``:
    ``lander_estimate`` = true - estimated lander, ``tracking`` = estimated lander - reference (the
    service's view; its estimate is the newest sample, a few ms old), ``reference`` = reference -
    (estimated pad + clearance), ``carrier_estimate`` = estimated - true pad (the carrier's centre
    for SIH). Truth at the trace's tick times (the service and the harness share this machine's
    clock), so the estimate terms include the age of the newest sample at the tick (at the
    carrier's 1 m/s, 1-3 cm along its track); ``shift_s`` shifts the truth further."""

    samples: int
    window_s: float
    shift_s: float
    truth: Term
    lander_estimate: Term
    tracking: Term
    reference: Term
    carrier_estimate: Term


def rehearsal_budget(
    report: dict[str, Any], trace: dict[str, Any], truth: dict[str, Truth], shift_s: float = 0.0
) -> RehearsalBudget:
    """:class:`RehearsalBudget` of a rehearsal run (REPORT.json with REHEARSE and CLIMB_AWAY marks,
    trace.json with pos_enu_m, ref_enu_m, carrier_enu_m on the service's clock)."""
    marks = {m["to"]: m["t_s"] for m in report.get("mission", [])}
    if "REHEARSE" not in marks or "CLIMB_AWAY" not in marks:
        raise ValueError("not a rehearsal that held: no REHEARSE and CLIMB_AWAY in the report's mission")
    a, b = marks["REHEARSE"] + REHEARSAL_SETTLE_S, marks["CLIMB_AWAY"]
    t = np.asarray(trace["t_s"], dtype=float)
    sel = (t >= a) & (t <= b)
    est = np.asarray(trace["pos_enu_m"], dtype=float)[sel]
    ref = np.asarray(trace["ref_enu_m"], dtype=float)[sel]
    pad = np.asarray(trace["carrier_enu_m"], dtype=float)[sel]
    tu = t[sel] + float(report["t0_unix_s"]) + shift_s
    pl, _ = truth["lander"].at(tu)
    pc, vc = truth["carrier"].at(tu)
    clr = np.array([0.0, 0.0, CLEARANCE_M])
    along = vc[:, 0:2] / np.maximum(np.linalg.norm(vc[:, 0:2], axis=1, keepdims=True), 1e-9)
    return RehearsalBudget(
        samples=int(sel.sum()),
        window_s=float(b - a),
        shift_s=shift_s,
        truth=_term(pl - pc - clr, along),
        lander_estimate=_term(pl - est, along),
        tracking=_term(est - ref, along),
        reference=_term(ref - pad - clr, along),
        carrier_estimate=_term(pad - pc, along),
    )


def px4_hold_wander_m(report: dict[str, Any], lander: Truth) -> float | None:
    """Horizontal RMS (m, truth, about its mean) of the lander in PX4's own hold before the service
    took it (``HOLD_WINDOW_S`` before OFFBOARD): what PX4's position controller does with the same
    EKF2 estimate. None when the lander was still moving then (median speed over
    ``HOVER_MAX_MPS``: the take-off had not settled) or no truth covers the window."""
    marks = {m["to"]: m["t_s"] for m in report.get("mission", [])}
    t_eng = float(report["t0_unix_s"]) + marks["APPROACH"]
    sel = (lander.t_unix_s > t_eng - HOLD_WINDOW_S[0]) & (lander.t_unix_s < t_eng - HOLD_WINDOW_S[1])
    if sel.sum() < 10 or float(np.median(np.linalg.norm(lander.vel_enu_mps[sel], axis=1))) > HOVER_MAX_MPS:
        return None
    p = lander.pos_enu_m[sel, 0:2]
    return float(np.sqrt(np.mean(np.sum((p - p.mean(axis=0)) ** 2, axis=1))))


def budget(tlog: Path, truth_csv: Path, report_json: Path, trace_json: Path | None) -> dict[str, Any]:
    """Everything above for one run, as a dict (JSON-ready)."""
    truth = load_truth(truth_csv)
    report = json.loads(report_json.read_text())
    marks = {m["to"]: m["t_s"] for m in report.get("mission", [])}
    t0 = float(report["t0_unix_s"])
    t_from = t0 + marks.get("APPROACH", 0.0)
    t_to = t0 + max(m["t_s"] for m in report["mission"])
    out: dict[str, Any] = {"estimate_errors": {}}
    for sysid, name in VEHICLE_NAME.items():
        if name in truth:
            out["estimate_errors"][name] = asdict(
                estimate_errors(load_local_position(tlog, sysid), truth[name], t_from, t_to)
            )
    if "APPROACH" in marks:
        out["px4_hold_wander_m"] = px4_hold_wander_m(report, truth["lander"])
    if trace_json is not None and "REHEARSE" in marks:
        out["rehearsal"] = asdict(rehearsal_budget(report, json.loads(trace_json.read_text()), truth))
    return out


def _print(b: dict[str, Any]) -> None:
    for name, e in b["estimate_errors"].items():
        print(
            f"{name}: PX4 estimate - truth over {e['samples']} samples"
            f" (truth shifted {e['shift_s'] * 1e3:+.0f} ms):"
            f" position RMS e/n/u {e['pos_rms_m'][0]:.3f} {e['pos_rms_m'][1]:.3f} {e['pos_rms_m'][2]:.3f} m,"
            f" velocity {e['vel_rms_mps'][0]:.3f} {e['vel_rms_mps'][1]:.3f} {e['vel_rms_mps'][2]:.3f} m/s"
            f" (1-s means {e['vel_1s_rms_mps']:.3f}),"
            f" coupling {e['coupling'][0]:.2f} / {e['coupling'][1]:.2f}"
        )
    if b.get("px4_hold_wander_m") is not None:
        print(f"PX4's own hold before OFFBOARD: horizontal wander {b['px4_hold_wander_m']:.3f} m RMS (truth)")
    r = b.get("rehearsal")
    if r:
        print(f"rehearsal, {r['samples']} ticks over {r['window_s']:.1f} s (m; along/cross/up: mean std):")
        for k in ("truth", "lander_estimate", "tracking", "reference", "carrier_estimate"):
            t = r[k]
            print(
                f"  {k:17s} RMS {t['rms']:.3f}  along {t['along_mean']:+.3f} {t['along_std']:.3f}"
                f"  cross {t['cross_mean']:+.3f} {t['cross_std']:.3f}"
                f"  up {t['up_mean']:+.3f} {t['up_std']:.3f}"
            )


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n", 1)[0])
    ap.add_argument("rundir", nargs="?", type=Path, help="a run folder (service.tlog, truth.csv, ...)")
    ap.add_argument("--prefix", help="recorded files PREFIX.tlog, PREFIX_truth.csv, PREFIX.report.json, ...")
    ap.add_argument("--json", type=Path, help="write the figures here")
    a = ap.parse_args(argv)
    if a.prefix:
        p = a.prefix
        files = (Path(p + ".tlog"), Path(p + "_truth.csv"), Path(p + ".report.json"), Path(p + ".trace.json"))
    elif a.rundir:
        d = a.rundir
        files = (d / "service.tlog", d / "truth.csv", d / "REPORT.json", d / "trace.json")
    else:
        ap.error("RUNDIR or --prefix")
    missing = [str(f) for f in files[:3] if not f.is_file()]
    if missing:
        print(f"missing: {', '.join(missing)}", file=sys.stderr)
        return 2
    b = budget(files[0], files[1], files[2], files[3] if files[3].is_file() else None)
    _print(b)
    if a.json:
        a.json.write_text(json.dumps(b, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
