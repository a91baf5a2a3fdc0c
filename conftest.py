"""Suite-wide: how the tests share this machine's cores under pytest-xdist.

The README's test command runs two workers (``-n 2 --dist loadgroup``). Every test that flies in
wall-clock time (the ``sitl`` ones: mock, service, MAVProxy, MAVSDK as subprocesses over UDP) or
starts processes of its own to compute (the Dask campaign's workers) goes to one worker, one at a
time, so a real-time landing never has more than one busy test process beside it (which
``bench/bench_cpu_budget.py`` measures it survives); the numeric tests share the other worker.
"""

from __future__ import annotations

import pytest

WALL_CLOCK_GROUP = "wall_clock"
_SPAWNS_WORKERS = ("tests/campaign/test_dask_campaign.py",)


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    for item in items:
        path = item.nodeid.split("::", 1)[0]
        if item.get_closest_marker("sitl") is not None or path in _SPAWNS_WORKERS:
            item.add_marker(pytest.mark.xdist_group(WALL_CLOCK_GROUP))
