"""The degradation ladder: which controller flies the vehicle, decided from measured health.

Each rung needs less computation than the one above, and the last needs none of ours:

| rung | who commands | needs |
|---|---|---|
| ``NMPC`` | the NMPC tracking the SCP plan (or the last good plan) | a QP per tick |
| ``CLOSED_FORM`` | :class:`tracking.fallback.ClosedFormTracker` on the same reference | microseconds |
| ``PX4`` | PX4's own HOLD (AUTO.LOITER) or LAND: the companion stops commanding | nothing |

Triggers are measured, never guessed: control ticks that overran their period, NMPC failures in a
row, the vehicle state older than its budget, a sink rate or height relative to the pad outside
the plan's tolerance (the vertical envelope). ``CLOSED_FORM`` returns to ``NMPC`` after
``recover_s`` of healthy ticks (the NMPC is the better tracker when it has the CPU); ``PX4`` is
final for the landing: once handed over, the companion never takes the vehicle back by itself.

Pure logic, time passed in; no I/O.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import IntEnum


class Rung(IntEnum):
    NMPC = 0
    CLOSED_FORM = 1
    PX4 = 2


@dataclass(frozen=True)
class LadderConfig:
    """``overrun_factor``: a tick whose compute took longer than this fraction of the control period
    overran; ``overruns_to_drop``: this many overruns in a row -> ``CLOSED_FORM``;
    ``nmpc_failures_to_drop``: this many failed NMPC solves in a row -> ``CLOSED_FORM``;
    ``gap_factor``: ticks this many periods apart mean the loop itself is starved;
    ``gaps_to_drop`` such gaps within ``gap_window_s`` -> ``CLOSED_FORM`` (one gap is the process
    descheduled once, not the NMPC short of time: beside one busy process on a computer 3x slower
    than the quiet figures, every single 80-150 ms gap dropped the rung for 2 s, closed-form flew
    675-810 ticks of a landing, 0.95 m off the pad at the gate, and one touched down at 0.57 m/s;
    the NMPC's own overruns and failures still drop it at once);
    ``gaps_to_px4``: this many starved ticks in a row while already on ``CLOSED_FORM`` -> ``PX4``;
    (on ``CLOSED_FORM`` only gaps_to_drop - 1 within the window, or an overrun, restart the
    recovery: a lone gap does not hold the closed form any more than it drops the NMPC);
    ``state_budget_s``: vehicle state older than this -> ``PX4`` at once (nothing to close the loop
    on); ``recover_s``: healthy time before ``CLOSED_FORM`` returns to ``NMPC``;
    ``max_sink_excess_mps`` / ``max_height_deficit_m``: the vertical envelope -- sinking faster than
    the reference by more than this, or lower than the reference by more than this, is a failure of
    tracking the companion cannot be trusted to fix: ``PX4`` (its HOLD brakes and holds height);
    ``sink_hold_s``: the sink excess must last this long (one tick over it is a transient: a plan
    switch, a late sample; tripped on one tick it handed a sound real-UDP landing to HOLD in CI);
    the height deficit counts at once."""

    overrun_factor: float = 0.8
    overruns_to_drop: int = 3
    nmpc_failures_to_drop: int = 3
    gap_factor: float = 4.0
    gaps_to_drop: int = 3
    gap_window_s: float = 2.0
    gaps_to_px4: int = 5
    state_budget_s: float = 0.3
    recover_s: float = 2.0
    max_sink_excess_mps: float = 1.5
    max_height_deficit_m: float = 1.0
    sink_hold_s: float = 0.2

    def __post_init__(self) -> None:
        for name in (
            "overrun_factor",
            "gap_factor",
            "gap_window_s",
            "state_budget_s",
            "recover_s",
            "max_sink_excess_mps",
            "max_height_deficit_m",
            "sink_hold_s",
        ):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"ladder.{name} = {v}: must be > 0")
        for name in ("overruns_to_drop", "nmpc_failures_to_drop", "gaps_to_drop", "gaps_to_px4"):
            if getattr(self, name) < 1:
                raise ValueError(f"ladder.{name} = {getattr(self, name)}: must be >= 1")


@dataclass(frozen=True)
class TickHealth:
    """What one control tick measured. ``compute_s``: the previous tick's compute time;
    ``interval_s``: time since the previous tick; ``nmpc_ok``: the NMPC's last solve succeeded (None
    when it did not run); ``state_age_s``: age of the vehicle state; ``sink_excess_mps``: how much
    faster than the reference the vehicle sinks (relative to the pad, >0 = faster); ``height_deficit_m``:
    how far below the reference it is (>0 = lower); both None outside a landing."""

    t_s: float
    period_s: float
    compute_s: float
    interval_s: float
    nmpc_ok: bool | None
    state_age_s: float
    sink_excess_mps: float | None = None
    height_deficit_m: float | None = None


@dataclass(frozen=True)
class LadderDecision:
    rung: Rung
    changed: bool
    reason: str  # why it moved ("" when it did not)


class DegradationLadder:
    def __init__(self, config: LadderConfig | None = None) -> None:
        self.config = config or LadderConfig()
        self.rung = Rung.NMPC
        self._overruns = 0
        self._nmpc_failures = 0
        self._gaps = 0
        self._gap_times: list[float] = []  # starved ticks on the NMPC rung, within gap_window_s
        self._healthy_since: float | None = None
        self._sinking_since: float | None = None
        self.history: list[tuple[float, Rung, str]] = []
        # what the computer gave, counted whatever the rung (the report's "compute" block): ticks
        # over gap_factor periods apart, and steps down the ladder for starved or overrun ticks
        self.starved_ticks = 0
        self.compute_drops = 0
        self._missed: list[tuple[float, float]] = []  # (t, interval beyond the period) of missed ticks

    @property
    def late_by_s(self) -> float:
        """The longest a tick of the last ``gap_window_s`` came after its period, counting only
        missed ticks (over two periods apart, not the jitter of ticking on telemetry); 0 when
        none: how much staler than usual a starved loop's estimate may be (s)."""
        return max((g for _, g in self._missed), default=0.0)

    def _move(self, t_s: float, rung: Rung, why: str) -> LadderDecision:
        self.rung = rung
        self._healthy_since = None
        self._overruns = self._gaps = 0  # each rung counts its own streaks
        self._gap_times = []
        self.history.append((t_s, rung, why))
        return LadderDecision(rung, True, why)

    def step(self, h: TickHealth) -> LadderDecision:
        c = self.config
        self._missed = [m for m in self._missed if h.t_s - m[0] < c.gap_window_s]
        if h.interval_s > 2.0 * h.period_s:
            self._missed.append((h.t_s, h.interval_s - h.period_s))
        if self.rung == Rung.PX4:
            return LadderDecision(Rung.PX4, False, "")
        vals = (h.compute_s, h.interval_s, h.state_age_s)
        if not all(math.isfinite(v) for v in vals) or h.state_age_s > c.state_budget_s:
            return self._move(
                h.t_s, Rung.PX4, f"vehicle state {h.state_age_s:.2f} s old (budget {c.state_budget_s:.2f} s)"
            )
        if h.sink_excess_mps is not None and h.sink_excess_mps > c.max_sink_excess_mps:
            if self._sinking_since is None:
                self._sinking_since = h.t_s
            if h.t_s - self._sinking_since >= c.sink_hold_s - 1e-9:
                held = h.t_s - self._sinking_since
                return self._move(
                    h.t_s,
                    Rung.PX4,
                    f"sinking {h.sink_excess_mps:.2f} m/s faster than planned for {held:.2f} s",
                )
        else:
            self._sinking_since = None
        if h.height_deficit_m is not None and h.height_deficit_m > c.max_height_deficit_m:
            return self._move(h.t_s, Rung.PX4, f"{h.height_deficit_m:.2f} m below the plan")
        overran = h.compute_s > c.overrun_factor * h.period_s
        starved = h.interval_s > c.gap_factor * h.period_s
        self._overruns = self._overruns + 1 if overran else 0
        self._gaps = self._gaps + 1 if starved else 0
        self.starved_ticks += int(starved)
        if h.nmpc_ok is not None:
            self._nmpc_failures = 0 if h.nmpc_ok else self._nmpc_failures + 1
        if starved:  # starved ticks within the window: what drops the NMPC and holds the closed form
            self._gap_times = [t for t in self._gap_times if h.t_s - t < c.gap_window_s] + [h.t_s]
        if self.rung == Rung.CLOSED_FORM and self._gaps >= c.gaps_to_px4:
            self.compute_drops += 1
            return self._move(
                h.t_s,
                Rung.PX4,
                f"control loop starved: {self._gaps} ticks over {c.gap_factor:.0f} periods apart",
            )
        if self.rung == Rung.NMPC:
            if self._overruns >= c.overruns_to_drop:
                self.compute_drops += 1
                return self._move(h.t_s, Rung.CLOSED_FORM, f"{self._overruns} control ticks overran in a row")
            if self._nmpc_failures >= c.nmpc_failures_to_drop:
                return self._move(h.t_s, Rung.CLOSED_FORM, f"{self._nmpc_failures} NMPC failures in a row")
            if starved and len(self._gap_times) >= c.gaps_to_drop:
                self.compute_drops += 1
                return self._move(
                    h.t_s,
                    Rung.CLOSED_FORM,
                    f"{len(self._gap_times)} ticks over {c.gap_factor:.0f} periods after the last "
                    f"within {c.gap_window_s:.1f} s (the latest {h.interval_s * 1e3:.0f} ms)",
                )
            return LadderDecision(Rung.NMPC, False, "")
        # CLOSED_FORM: back to the NMPC after recover_s without an overrun and without gaps as
        # close together as gaps_to_drop - 1 within gap_window_s (hysteresis below the drop). A
        # lone gap is the scheduler's, whichever rung flies: counted singly it held the closed
        # form for 10.7 s of a genuine-PX4 rehearsal (a gap every 0.4-2 s on the loaded SITL host,
        # none close enough to drop the NMPC), station keeping 0.22 m RMS instead of 0.05-0.10
        crowded = starved and len(self._gap_times) >= max(c.gaps_to_drop - 1, 1)
        if overran or crowded:
            self._healthy_since = None
        elif self._healthy_since is None:
            self._healthy_since = h.t_s
        elif h.t_s - self._healthy_since >= c.recover_s:
            self._nmpc_failures = 0
            return self._move(h.t_s, Rung.NMPC, f"healthy for {c.recover_s:.1f} s")
        return LadderDecision(self.rung, False, "")
