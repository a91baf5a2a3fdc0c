"""The alignment gate of the terminal descent (mission.align_*), in a closed-loop landing of the
guidance core against the px4-sih mock in virtual time (the campaign's run_one)."""

from __future__ import annotations

from pathlib import Path

from companion.campaign.adapter import run_one
from companion.campaign.spec import load_case

CASE = Path(__file__).parent / "data" / "gusty_sliding_touchdown.toml"


def test_a_gust_near_the_pad_stops_the_descent_at_the_gate_instead_of_a_sliding_touchdown() -> None:
    """Without the gate this case touched down 0.27 m off the centre sliding at 0.56 m/s (a crash
    on the mock). With it the descent stops at the gate until aligned: never a crash, and the
    event says why."""
    out = run_one(load_case(CASE))
    assert out.outcome != "crashed", out.detail
    assert any("alignment gate" in e for e in out.events), out.events[-10:]
