"""Suite-wide: how the tests share this machine's cores.

Every test that flies in wall-clock time (the ``sitl`` ones: mock, service, MAVProxy, MAVSDK as
subprocesses over UDP) or starts processes of its own to compute (the Dask campaign's workers) is
marked ``wall_clock``. The README's test command runs the rest on two pytest-xdist workers
(``-m "not wall_clock" -n 2``), then the ``wall_clock`` tests one at a time with the machine to
themselves (``-m wall_clock``): a real-time landing's outcome then depends on the service, not on
which numeric test the other worker happens to run. A ``sitl`` test also marked ``shares_cores``
measures a link, not a flight (``avc-lander check``: rates, parameters, signing, sequence
numbers over real UDP): its outcome does not depend on having the cores to itself, so it runs with
the numeric tests (it waits on sockets most of the time; measured passing beside two busy
processes and beside the other pytest worker). Landing beside busy processes is tested on
purpose, with a hog of known size (``test_a_busy_process_beside_the_service_never_ends_in_a_crash``)
and measured by ``bench/bench_cpu_budget.py``. Why: on a computer 3-4x slower than the README's
quiet figures a landing beside a multi-threaded pytest worker touched down at 0.51-0.60 m/s (a
crash on the mock) in 2 of 8 flights of one run. Under ``-n 2 --dist loadgroup`` on the whole
suite the ``wall_clock`` tests still share one worker (group ``wall_clock``), one at a time.
"""

from __future__ import annotations

import pytest

WALL_CLOCK_GROUP = "wall_clock"
_SPAWNS_WORKERS = ("tests/campaign/test_dask_campaign.py",)


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    for item in items:
        path = item.nodeid.split("::", 1)[0]
        sitl, shares = item.get_closest_marker("sitl"), item.get_closest_marker("shares_cores")
        flies = sitl is not None and shares is None
        if flies or path in _SPAWNS_WORKERS:
            item.add_marker(pytest.mark.wall_clock)
            item.add_marker(pytest.mark.xdist_group(WALL_CLOCK_GROUP))
