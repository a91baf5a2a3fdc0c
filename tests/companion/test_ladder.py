"""The degradation ladder (companion.ladder): each rung's trigger, recovery, and finality of PX4."""

from __future__ import annotations

import pytest

from companion.ladder import DegradationLadder, LadderConfig, Rung, TickHealth

P = 0.02  # 50 Hz


def h(
    t: float,
    compute: float = 0.003,
    interval: float = P,
    ok: bool | None = True,
    age: float = 0.02,
    sink: float | None = None,
    deficit: float | None = None,
) -> TickHealth:
    return TickHealth(t, P, compute, interval, ok, age, sink, deficit)


def test_healthy_ticks_stay_on_the_nmpc() -> None:
    lad = DegradationLadder()
    for k in range(500):
        assert lad.step(h(k * P)).rung == Rung.NMPC
    assert lad.history == []


def test_overruns_in_a_row_drop_to_closed_form_but_isolated_ones_do_not() -> None:
    lad = DegradationLadder(LadderConfig(overruns_to_drop=3))
    for k in range(50):  # one overrun in three: never three in a row
        assert lad.step(h(k * P, compute=0.03 if k % 3 == 0 else 0.003)).rung == Rung.NMPC
    lad.step(h(1.0, compute=0.03))
    lad.step(h(1.02, compute=0.03))
    d = lad.step(h(1.04, compute=0.03))
    assert d.changed and d.rung == Rung.CLOSED_FORM and "overran" in d.reason


def test_nmpc_failures_in_a_row_drop_to_closed_form_and_it_recovers_when_healthy() -> None:
    cfg = LadderConfig(nmpc_failures_to_drop=3, recover_s=2.0)
    lad = DegradationLadder(cfg)
    for k in range(2):
        assert lad.step(h(k * P, ok=False)).rung == Rung.NMPC
    d = lad.step(h(2 * P, ok=False))
    assert d.rung == Rung.CLOSED_FORM and "NMPC failures" in d.reason
    t = 3 * P
    while t < 3 * P + 1.99:  # healthy, closed-form flying (the NMPC not run: ok None)
        assert lad.step(h(t, ok=None)).rung == Rung.CLOSED_FORM
        t += P
    for _ in range(3):
        t += P
        d = lad.step(h(t, ok=None))
    assert d.rung == Rung.NMPC and lad.history[-1][1] == Rung.NMPC


def test_isolated_gaps_stay_on_the_nmpc_but_repeated_ones_drop_to_closed_form() -> None:
    """One tick 100 ms late is the process descheduled once (a busy computer): the NMPC keeps
    flying; three within the window mean the loop is starved."""
    lad = DegradationLadder(LadderConfig(gap_factor=4.0, gaps_to_drop=3, gap_window_s=2.0))
    t = 0.0
    for _ in range(6):  # a gap every 1.1 s: never three within 2 s
        t += 1.1
        assert lad.step(h(t, interval=0.1)).rung == Rung.NMPC
        for _ in range(5):
            t += P
            assert lad.step(h(t)).rung == Rung.NMPC
    assert lad.history == []
    t += 2.0  # the last isolated gap out of the window
    for k in range(2):
        t += 0.1
        assert lad.step(h(t, interval=0.1)).rung == Rung.NMPC, k
    t += 0.1
    d = lad.step(h(t, interval=0.1))
    assert d.changed and d.rung == Rung.CLOSED_FORM and "3 ticks" in d.reason


def test_lone_gaps_do_not_hold_the_closed_form_but_crowded_ones_do() -> None:
    """Recovery mirrors the drop, with hysteresis: a gap every 1.1 s (which never drops the NMPC)
    lets the closed form hand back after recover_s; a gap every 0.5 s (two within the window)
    keeps restarting it."""
    cfg = LadderConfig(
        gap_factor=4.0, gaps_to_drop=3, gap_window_s=2.0, recover_s=2.0, nmpc_failures_to_drop=1
    )

    def fly(gap_every_s: float) -> list[tuple[float, Rung, str]]:
        lad = DegradationLadder(cfg)
        assert lad.step(h(0.0, ok=False)).rung == Rung.CLOSED_FORM
        t, next_gap = 0.0, gap_every_s
        while t < 8.0:
            gap = t + P >= next_gap
            t += 0.1 if gap else P
            next_gap += gap_every_s if gap else 0.0
            lad.step(h(t, interval=0.1 if gap else P, ok=True if lad.rung == Rung.NMPC else None))
        return lad.history

    lone = fly(1.1)
    assert [r for _, r, _ in lone] == [Rung.CLOSED_FORM, Rung.NMPC]  # back, and the NMPC stays
    assert 1.9 < lone[1][0] < 2.3 and lone[1][2].startswith("healthy")
    crowded = fly(0.5)
    assert [r for _, r, _ in crowded] == [Rung.CLOSED_FORM]


def test_a_starved_loop_goes_closed_form_then_to_px4_which_is_final() -> None:
    lad = DegradationLadder(LadderConfig(gap_factor=4.0, gaps_to_drop=1, gaps_to_px4=5))
    assert lad.step(h(0.0, interval=0.1)).rung == Rung.CLOSED_FORM
    t = 0.0
    for _ in range(4):
        t += 0.1
        assert lad.step(h(t, interval=0.1)).rung == Rung.CLOSED_FORM
    t += 0.1
    d = lad.step(h(t, interval=0.1))
    assert d.rung == Rung.PX4 and "starved" in d.reason
    for k in range(200):  # healthy again: still PX4's
        assert lad.step(h(t + k * P)).rung == Rung.PX4
    # what the report's "compute" block reads: six starved ticks, two steps down for them
    assert lad.starved_ticks == 6 and lad.compute_drops == 2


def test_compute_counters_count_starvation_and_overruns_not_nmpc_failures() -> None:
    lad = DegradationLadder(LadderConfig(overruns_to_drop=3, nmpc_failures_to_drop=3))
    for k in range(3):
        lad.step(h(k * P, ok=False))
    assert lad.rung == Rung.CLOSED_FORM and lad.compute_drops == 0 and lad.starved_ticks == 0
    quiet = DegradationLadder()
    for k in range(500):
        quiet.step(h(k * P))
    assert quiet.starved_ticks == 0 and quiet.compute_drops == 0
    busy = DegradationLadder(LadderConfig(overruns_to_drop=3))
    for k in range(3):
        busy.step(h(k * P, compute=0.03))
    assert busy.rung == Rung.CLOSED_FORM and busy.compute_drops == 1
    one_gap = DegradationLadder()
    one_gap.step(h(0.0, interval=0.1))
    assert one_gap.starved_ticks == 1 and one_gap.compute_drops == 0 and one_gap.rung == Rung.NMPC


@pytest.mark.parametrize(
    ("kw", "why"),
    [
        ({"age": 0.5}, "old"),
        ({"age": float("inf")}, "old"),
        ({"deficit": 1.2}, "below the plan"),
    ],
)
def test_stale_state_and_the_vertical_envelope_hand_to_px4_at_once(kw: dict, why: str) -> None:
    lad = DegradationLadder()
    d = lad.step(h(0.0, **kw))
    assert d.rung == Rung.PX4 and why in d.reason


def test_sinking_faster_than_planned_hands_to_px4_once_it_lasts() -> None:
    lad = DegradationLadder()
    hold = lad.config.sink_hold_s
    assert lad.step(h(0.0, sink=1.8)).rung == Rung.NMPC  # one tick: a transient
    assert lad.step(h(0.02, sink=0.3)).rung == Rung.NMPC  # and it is over: the clock restarts
    for k in range(round(hold / 0.02)):
        assert lad.step(h(0.04 + 0.02 * k, sink=1.8)).rung == Rung.NMPC
    d = lad.step(h(0.04 + hold, sink=1.8))
    assert d.rung == Rung.PX4 and "sinking 1.80 m/s faster than planned" in d.reason


def test_inside_the_vertical_envelope_nothing_happens() -> None:
    lad = DegradationLadder()
    assert lad.step(h(0.0, sink=0.5, deficit=0.4)).rung == Rung.NMPC


def test_config_names_the_bad_field() -> None:
    with pytest.raises(ValueError, match=r"ladder\.gaps_to_px4"):
        LadderConfig(gaps_to_px4=0)
    with pytest.raises(ValueError, match=r"ladder\.gaps_to_drop"):
        LadderConfig(gaps_to_drop=0)
    with pytest.raises(ValueError, match=r"ladder\.gap_window_s"):
        LadderConfig(gap_window_s=0.0)
    with pytest.raises(ValueError, match=r"ladder\.state_budget_s"):
        LadderConfig(state_budget_s=-1.0)


def test_late_by_is_the_longest_missed_tick_of_the_window_not_the_jitter() -> None:
    lad = DegradationLadder(LadderConfig(gap_window_s=2.0))
    lad.step(h(0.0, interval=1.9 * P))  # jitter of ticking on telemetry: not a missed tick
    assert lad.late_by_s == 0.0
    lad.step(h(0.1, interval=0.1))
    lad.step(h(0.5, interval=0.06))
    assert abs(lad.late_by_s - (0.1 - P)) < 1e-12  # the longest, less one period
    lad.step(h(2.11, interval=P))
    assert abs(lad.late_by_s - (0.06 - P)) < 1e-12  # the 0.1 s one left the 2 s window
    lad.step(h(2.6, interval=P))
    assert lad.late_by_s == 0.0
