"""Observability: the live status line and REPORT.json.

On a TTY the status is one line rewritten in place (``\\r``) a few times per second; otherwise
(logs, pipes, CI) it is a plain log line about once per second. REPORT.json carries the keys of
``avc-lander sim``'s RUN.json plus the service's own (see :func:`report_dict`).
"""

from __future__ import annotations

import json
import math
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any

import numpy as np


def pct(a: list[float], q: float) -> float | None:
    """Percentile of ``a`` or None when empty (JSON null)."""
    return float(np.percentile(a, q)) if a else None


def finite_or_none(v: float) -> float | None:
    return float(v) if v is not None and math.isfinite(v) else None


@dataclass(frozen=True)
class StatusSnapshot:
    """One status line's worth of facts."""

    t_s: float
    state: str
    mode: str
    distance_to_pad_m: float
    height_above_pad_m: float
    replan_hz: float
    nmpc_ms: float
    setpoint_hz: float
    carrier_age_s: float
    failsafes: int


def format_status(s: StatusSnapshot) -> str:
    def f(v: float, fmt: str) -> str:
        return format(v, fmt) if math.isfinite(v) else "-"

    return (
        f"t={s.t_s:6.1f}s {s.state:<12} PX4 {s.mode:<12} pad {f(s.distance_to_pad_m, '5.2f')} m "
        f"(dz {f(s.height_above_pad_m, '+5.2f')}) replan {f(s.replan_hz, '4.1f')} Hz "
        f"nmpc {f(s.nmpc_ms, '4.2f')} ms sp {f(s.setpoint_hz, '4.0f')} Hz "
        f"carrier age {f(s.carrier_age_s, '4.2f')} s failsafes {s.failsafes}"
    )


class StatusLine:
    """Writes status snapshots: in place on a TTY, as log lines otherwise; ``quiet`` = nothing."""

    def __init__(self, stream: IO[str] | None = None, *, tty: bool | None = None, quiet: bool = False):
        self.stream = stream or sys.stderr
        self.tty = self.stream.isatty() if tty is None else tty
        self.quiet = quiet
        self._last_len = 0
        self._open_line = False

    @property
    def period_s(self) -> float:
        return 0.2 if self.tty else 1.0

    def show(self, snap: StatusSnapshot) -> None:
        if self.quiet:
            return
        text = format_status(snap)
        if self.tty:
            pad = max(self._last_len - len(text), 0)
            self.stream.write("\r" + text + " " * pad)
            self._last_len = len(text)
            self._open_line = True
        else:
            self.stream.write("[status] " + text + "\n")
        self.stream.flush()

    def log(self, text: str) -> None:
        """A log line that does not garble the status line."""
        if self.quiet:
            return
        if self._open_line:
            self.stream.write("\n")
            self._open_line = False
            self._last_len = 0
        self.stream.write(text + "\n")
        self.stream.flush()

    def close(self) -> None:
        if self._open_line and not self.quiet:
            self.stream.write("\n")
            self.stream.flush()
        self._open_line = False


@dataclass
class FlightRecord:
    """What the service measured during a run (lists grow per tick; bounded by the run length)."""

    nmpc_ms: list[float] = field(default_factory=list)
    replan_ms: list[float] = field(default_factory=list)
    warm_replan_ms: list[float] = field(default_factory=list)  # the replans warm-started from a plan
    latency_ms: list[float] = field(default_factory=list)
    tick_ms: list[float] = field(default_factory=list)  # control tick compute (watchdogs..encode)
    sq_track_err: list[float] = field(default_factory=list)
    # per plan switch (a replan taking over from the reference it blends from): the new plan's
    # start minus that reference then (ENU m), see NmpcTracker.switch_offset
    switch_offsets: list[list[float]] = field(default_factory=list)
    # per tracking sample: the clock (s) and the reference then (ENU m), for a truth to meet it
    track_t: list[float] = field(default_factory=list)
    track_ref_now: list[list[float]] = field(default_factory=list)
    events: list[str] = field(default_factory=list)
    failsafes: list[dict[str, Any]] = field(default_factory=list)
    setpoints_sent: int = 0
    setpoints_replaced: int = 0
    closed_form_ticks: int = 0  # ticks flown by the closed-form tracker (the NMPC failed or was off)
    hold_floor_ticks: int = 0  # ticks whose thrust the hold envelope raised (companion.safety.HoldEnvelope)
    touchdown_guard_ticks: int = 0  # ticks whose thrust the touchdown guard raised (limits.touchdown_*)
    deck_guard_ticks: int = 0  # ... off the pad, kept limits.deck_clearance_m above the deck
    telemetry_gaps: int = 0  # vehicle telemetry gaps ridden out far from the pad (timeouts.vehicle_hold_s)
    take_backs: int = 0  # HOLDs for lost telemetry taken back near the pad (Mission._resume_after_gap)
    touchdown_tilt_cap_ticks: int = 0  # setpoints tilted back to TOUCHDOWN_TILT_CAP_DEG just above the pad
    stream_time_s: float = 0.0
    replans_ok: int = 0
    replans_failed: int = 0
    replans_late: int = 0
    landing_time_s: float = 0.0
    replan_active_s: float = 0.0  # time the SCP replanner was running (landing, before the terminal descent)
    terminal_reaims: int = 0
    align_holds: int = 0  # times the terminal descent stopped at the alignment gate (mission.align_*)
    terminal_time_s: float = 0.0
    max_tilt_deg: float = 0.0
    thrust_violation_n: float = 0.0
    touchdown_error_m: float = math.nan
    touchdown_relative_speed_mps: float = math.nan
    # rehearsal (mission.rehearsal_clearance_m): vehicle minus the rehearsal point while held (ENU m)
    rehearsal_err_m: list[list[float]] = field(default_factory=list)
    # trace for plots: t, flown position, reference position, carrier position (ENU m)
    trace_t: list[float] = field(default_factory=list)
    trace_pos: list[list[float]] = field(default_factory=list)
    trace_ref: list[list[float]] = field(default_factory=list)
    trace_carrier: list[list[float]] = field(default_factory=list)
    trace_state: list[str] = field(default_factory=list)
    trace_cmd: list[list[float]] = field(default_factory=list)  # sent q (wxyz) + normalized thrust


def rehearsal_summary(rec: FlightRecord, clearance_m: float) -> dict[str, Any] | None:
    """Station keeping at the rehearsal point (None when no rehearsal was asked): samples (control
    ticks) held, RMS of the 3-D, horizontal and vertical offset from the point (m), worst offset."""
    if clearance_m <= 0.0:
        return None
    e = np.asarray(rec.rehearsal_err_m, dtype=float).reshape(-1, 3)
    if len(e) == 0:
        return {
            "clearance_m": clearance_m,
            "samples": 0,
            "rms_m": None,
            "horizontal_rms_m": None,
            "vertical_rms_m": None,
            "max_m": None,
        }
    return {
        "clearance_m": clearance_m,
        "samples": len(e),
        "rms_m": float(np.sqrt(np.mean(np.sum(e**2, axis=1)))),
        "horizontal_rms_m": float(np.sqrt(np.mean(np.sum(e[:, 0:2] ** 2, axis=1)))),
        "vertical_rms_m": float(np.sqrt(np.mean(e[:, 2] ** 2))),
        "max_m": float(np.max(np.linalg.norm(e, axis=1))),
    }


def replan_offsets(offsets: list[list[float]]) -> dict[str, Any]:
    """What the replans reset of the tracking error: each plan starts from the vehicle's predicted
    state, so at its start it is this far (ENU m) from the reference it takes over from. ``p50`` /
    ``p90`` of the size, and the mean vector: a systematic tracking error (a lag, a vertical sag)
    that is reset at every replan and so only partly in ``tracking_rmse_m``."""
    d = np.asarray(offsets, dtype=float).reshape(-1, 3)
    n = np.linalg.norm(d, axis=1)
    return {
        "switches": len(d),
        "p50": pct(n.tolist(), 50),
        "p90": pct(n.tolist(), 90),
        "mean_enu": [float(a) for a in d.mean(axis=0)] if len(d) else None,
    }


def report_dict(
    core: Any,
    *,
    final_state: str,
    duration_s: float,
    malformed: int,
    counters: dict[str, Any],
    extra: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """REPORT.json from a :class:`companion.guidance.GuidanceCore`'s record: RUN.json's keys +
    final_state, setpoint_rate_hz, latency_ms, malformed_messages, failsafes (and the details
    behind them). ``events`` is the text log; ``event_log`` the same events typed (kind + fields)."""
    rec: FlightRecord = core.rec
    t0 = core.t0_s
    if core.landing_started_s is not None and core.last_tick_s is not None:
        rec.landing_time_s = max(core.last_tick_s - core.landing_started_s, 1e-6)
    replans = rec.replans_ok + rec.replans_failed + rec.replans_late
    est = core.carrier_est.stats
    res = est.residual_pos_m
    d: dict[str, Any] = {
        "landed": final_state == "landed",
        "touchdown_error_m": finite_or_none(rec.touchdown_error_m),
        "touchdown_relative_speed_mps": finite_or_none(rec.touchdown_relative_speed_mps),
        "tracking_rmse_m": float(math.sqrt(np.mean(rec.sq_track_err))) if rec.sq_track_err else None,
        "replan_offset_m": replan_offsets(rec.switch_offsets),
        "nmpc_ms": {"p50": pct(rec.nmpc_ms, 50), "p99": pct(rec.nmpc_ms, 99)},
        "replans": replans,
        "replans_ok": rec.replans_ok,
        "replans_failed": rec.replans_failed,
        "replans_late": rec.replans_late,
        "replan_ms": {"p50": pct(rec.replan_ms, 50), "p99": pct(rec.replan_ms, 99)},
        # the warm ones alone (real-time SCP from the last plan): cold plans take several times more
        "warm_replan_ms": {"p50": pct(rec.warm_replan_ms, 50), "p99": pct(rec.warm_replan_ms, 99)},
        # SCP replans per second while the replanner runs; the terminal descent (closed-form,
        # re-aimed at the newest carrier prediction) is counted on its own
        "replan_rate_hz": rec.replans_ok / rec.replan_active_s if rec.replan_active_s > 0 else None,
        "replan_active_s": rec.replan_active_s,
        "replan_rate_landing_hz": rec.replans_ok / rec.landing_time_s if rec.landing_time_s > 0 else None,
        "terminal_reaims": rec.terminal_reaims,
        "terminal_reaim_hz": rec.terminal_reaims / rec.terminal_time_s if rec.terminal_time_s > 0 else None,
        "max_tilt_deg": rec.max_tilt_deg,
        "rotor_thrust_violation_n": rec.thrust_violation_n,
        "nmpc_fallbacks": int(core.tracker.stats.fallbacks),
        "events": core.event_lines(),
        "event_log": [e.as_json(t0) for e in core.events],
        "final_state": final_state,
        "setpoint_rate_hz": rec.setpoints_sent / rec.stream_time_s if rec.stream_time_s > 0 else None,
        "latency_ms": {"p50": pct(rec.latency_ms, 50), "p99": pct(rec.latency_ms, 99)},
        "tick_ms": {"p50": pct(rec.tick_ms, 50), "p99": pct(rec.tick_ms, 99)},
        # whether the computer gave the service what it needs, as the service measured it: control
        # ticks over 4 periods apart, steps down the degradation ladder for them (or for overrun
        # ticks), and replans that missed their deadline (the smoke flights' outcome reads it)
        "compute": {
            "starved_ticks": core.ladder.starved_ticks,
            "ladder_drops": core.ladder.compute_drops,
            "replans_late": rec.replans_late,
        },
        "malformed_messages": malformed,
        "failsafes": list(rec.failsafes),
        "setpoints_sent": rec.setpoints_sent,
        "setpoints_replaced_by_gate": rec.setpoints_replaced,
        "closed_form_ticks": rec.closed_form_ticks,
        "hold_floor_ticks": rec.hold_floor_ticks,
        "touchdown_guard_ticks": rec.touchdown_guard_ticks,
        "deck_guard_ticks": rec.deck_guard_ticks,
        "touchdown_tilt_cap_ticks": rec.touchdown_tilt_cap_ticks,
        "telemetry_gaps": rec.telemetry_gaps,
        "take_backs": rec.take_backs,
        "align_holds": rec.align_holds,
        "rehearsal": rehearsal_summary(rec, core.cfg.mission.rehearsal_clearance_m),
        "round_trip_ms": {  # the setpoint round trip measured from PX4's ATTITUDE_TARGET echo
            "estimate": None if core.round_trip.round_trip_s is None else core.round_trip.round_trip_s * 1e3,
            "used": core.measured_round_trip_s * 1e3,
            "echoes": core.round_trip.echoes,
            "matched": core.round_trip.matched,
        },
        "duration_s": duration_s,
        "mission": [
            {"t_s": round(t - t0, 3), "from": tr.old.value, "to": tr.new.value, "why": tr.why}
            for t, tr in core.mission.history
        ],
        "counters": counters,
        "scenario": core.cfg.scenario,
        "hover_thrust_estimate": core.hover_est.hover_thrust_normalized,
        "go_arounds": core.mission.go_arounds,
        "carrier_estimator": {
            "updates": est.updates,
            "rejected_outliers": est.rejected_outliers,
            "duplicates": est.duplicates,
            "resets": est.resets,
            "turn_rate_radps": core.carrier_est.turn_rate_radps,
            "residual_pos_rms_m": float(np.sqrt(np.mean(np.square(res)))) if res else None,
        },
        "nmpc": core.compile_status,
    }
    if extra:
        d.update(extra)
    return d


def truth_tracking_rmse(
    track_t: list[float], track_ref: list[list[float]], truth_t: list[float], truth_pos: list[list[float]]
) -> float | None:
    """RMS (m) over the tracking samples of |true position - reference|: the truth (``truth_t``
    increasing, ``truth_pos`` (n, 3) ENU m) linearly interpolated at each sample's instant
    (``track_t``, same clock; ``track_ref`` (m, 3) the reference then). Samples outside the truth's
    span are left out; None when none is left. What ``avc-lander sim`` measures in process (the
    true position now against the reference now), for flights whose truth is another process's."""
    if not track_t or len(truth_t) < 2:
        return None
    tt, tp = np.asarray(truth_t, dtype=float), np.asarray(truth_pos, dtype=float)
    t, ref = np.asarray(track_t, dtype=float), np.asarray(track_ref, dtype=float)
    inside = (t >= tt[0]) & (t <= tt[-1])
    if not inside.any():
        return None
    t, ref = t[inside], ref[inside]
    true_pos = np.column_stack([np.interp(t, tt, tp[:, i]) for i in range(3)])
    return float(math.sqrt(np.mean(np.sum((true_pos - ref) ** 2, axis=1))))


def truth_block(trace: dict[str, Any], truth: dict[str, Any]) -> dict[str, Any]:
    """A report's ``truth`` (the keys of ``avc-lander sim``'s) from the service's trace and the
    mock's ``--truth-log`` document: what the mock saw, and the tracking RMSE against its truth.
    What needs the pad's true path (closest_above_pad_m, rehearsal_rms_m) is None here."""
    return {
        "crashed": bool(truth["crashed"]),
        "crash_reason": truth["crash_reason"],
        "touchdown": bool(truth["touchdown"]),
        "touchdown_speed_mps": truth["touchdown_speed_mps"],
        "max_ground_impact_mps": truth["max_ground_impact_mps"],
        "tracking_rmse_m": truth_tracking_rmse(
            trace.get("track_t_monotonic_s") or [],
            trace.get("track_ref_enu_m") or [],
            truth["t_monotonic_s"],
            truth["pos_enu_m"],
        ),
        "closest_above_pad_m": None,
        "rehearsal_rms_m": None,
    }


def truth_line(truth: dict[str, Any]) -> str:
    """One line of a report's ``truth`` block, as ``sim`` and ``demo`` print it."""
    rm = truth["tracking_rmse_m"]
    crashed = f"crashed ({truth['crash_reason']})" if truth["crashed"] else "no crash"
    return (
        f"truth (the mock's): touchdown {'yes' if truth['touchdown'] else 'no'}, {crashed}; tracking "
        f"RMSE against the true position {'-' if rm is None else f'{rm:.3f}'} m"
    )


def write_json(path: str | Path, data: dict[str, Any]) -> None:
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    tmp = p.with_name(p.name + ".tmp")
    tmp.write_text(json.dumps(_clean(data), indent=2, allow_nan=False, default=_json_default) + "\n")
    tmp.replace(p)


def _clean(o: Any) -> Any:
    """Non-finite floats -> None (JSON has no NaN), recursively."""
    if isinstance(o, float):
        return o if math.isfinite(o) else None
    if isinstance(o, dict):
        return {k: _clean(v) for k, v in o.items()}
    if isinstance(o, list | tuple):
        return [_clean(v) for v in o]
    return o


def _json_default(o: Any) -> Any:
    if isinstance(o, np.generic):
        v = o.item()
        return v if not isinstance(v, float) or math.isfinite(v) else None
    if isinstance(o, np.ndarray):
        return o.tolist()
    return str(o)
