"""Shared fixtures: one Planner and one LC-initialised plan per paper scenario (built once)."""

from __future__ import annotations

import pytest

from planning.planner import Planner, PlanResult
from planning.scenario import Scenario, load_scenario

PAPER = ("paper-1", "paper-2", "paper-3", "paper-4")
_cache: dict[str, tuple[Scenario, Planner, PlanResult]] = {}


def solved(name: str) -> tuple[Scenario, Planner, PlanResult]:
    if name not in _cache:
        sc = load_scenario(name)
        planner = Planner(sc)
        _cache[name] = (sc, planner, planner.plan(sc.start_state, 0.0, init="lc"))
    return _cache[name]


@pytest.fixture(params=PAPER)
def paper_case(request: pytest.FixtureRequest) -> tuple[Scenario, Planner, PlanResult]:
    return solved(request.param)
