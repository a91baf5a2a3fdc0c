"""A small campaign on a real Dask cluster: ``dask scheduler`` + ``dask worker`` subprocesses on
loopback, one worker killed mid-campaign, the client killed mid-campaign and resumed, same seed
-> same table, a case file replayed.

Cheap cases (``cheap_space.toml``: 2-3 m to a static or slow carrier, 2 Hz replanning, the ideal
profile), each one VirtualFlight of the guidance core, keep the module at ~9 landings; it is
marked slow.
"""

from __future__ import annotations

import json
import math
import os
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pytest

from companion.campaign.spec import load_case
from companion.campaign.store import RUNS_DIR, read_parts

pytestmark = pytest.mark.slow
HERE = Path(__file__).parent
SPACE = HERE / "cheap_space.toml"
BIN = Path(sys.executable).parent


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@dataclass
class Cluster:
    address: str
    log_dir: Path
    scheduler: subprocess.Popen[bytes]
    workers: dict[str, subprocess.Popen[bytes]] = field(default_factory=dict)

    def start_worker(self, name: str) -> None:
        with (self.log_dir / f"{name}.log").open("wb") as log:  # the child keeps its own handle
            self.workers[name] = self._popen(name, log)

    def _popen(self, name: str, log: Any) -> subprocess.Popen[bytes]:
        return subprocess.Popen(
            [
                str(BIN / "dask"),
                "worker",
                self.address,
                "--nthreads",
                "1",
                "--no-nanny",
                "--no-dashboard",
                "--name",
                name,
                "--host",
                "127.0.0.1",
            ],
            stdout=log,
            stderr=subprocess.STDOUT,
        )

    def registered(self) -> int:
        return (self.log_dir / "scheduler.log").read_text().count("Register worker")

    def wait_registered(self, n: int, timeout_s: float = 60.0) -> None:
        t_end = time.monotonic() + timeout_s
        while self.registered() < n:
            assert time.monotonic() < t_end, (self.log_dir / "scheduler.log").read_text()[-2000:]
            time.sleep(0.2)


def _stop(p: subprocess.Popen[bytes]) -> None:
    if p.poll() is None:
        p.terminate()
        try:
            p.wait(10)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait(10)


@pytest.fixture(scope="module")
def cluster(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Cluster]:
    logs = tmp_path_factory.mktemp("dask")
    port = _free_port()
    with (logs / "scheduler.log").open("wb") as log:
        sched = subprocess.Popen(
            [str(BIN / "dask"), "scheduler", "--host", "127.0.0.1", "--port", str(port), "--no-dashboard"],
            stdout=log,
            stderr=subprocess.STDOUT,
        )
    c = Cluster(f"tcp://127.0.0.1:{port}", logs, sched)
    try:
        c.start_worker("w0")
        c.start_worker("w1")
        c.wait_registered(2)
        yield c
    finally:
        for w in c.workers.values():
            _stop(w)
        _stop(sched)


def _campaign(cluster: Cluster, out: Path, runs: int, *extra: str) -> subprocess.Popen[str]:
    return subprocess.Popen(
        [
            str(BIN / "avc-lander"),
            "campaign",
            "--runs",
            str(runs),
            "--seed",
            "11",
            "--space",
            str(SPACE),
            "--scheduler",
            cluster.address,
            "--out",
            str(out),
            "--profile",
            "ideal",  # the cheap space lands on the ideal profile; px4-sih is the campaign's default
            *extra,
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )


@pytest.fixture(scope="module")
def campaign_a(cluster: Cluster, tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, str, float]:
    """4 runs; worker w0 is killed (SIGKILL) once the first run is stored, w2 joins later."""
    out = tmp_path_factory.mktemp("camp") / "a"
    proc = _campaign(cluster, out, 4)
    t_end = time.monotonic() + 300
    while not list((out / RUNS_DIR).glob("*.parquet")):
        assert proc.poll() is None, proc.communicate()[0]
        assert time.monotonic() < t_end
        time.sleep(0.2)
    os.kill(cluster.workers["w0"].pid, signal.SIGKILL)
    t_kill = time.time()
    assert cluster.workers["w0"].wait(10) == -signal.SIGKILL
    cluster.start_worker("w2")
    text, _ = proc.communicate(timeout=400)
    assert proc.returncode in (0, 1), text  # 1: some run crashed (a finding, not a failure)
    return out, text, t_kill


def test_campaign_survives_a_killed_worker_and_loses_nothing(campaign_a: tuple[Path, str, float]) -> None:
    out, text, t_kill = campaign_a
    runs = read_parts(out)
    assert sorted(runs) == ["c00000", "c00001", "c00002", "c00003"], text
    summary = json.loads((out / "summary.json").read_text())
    assert summary["runs"] == 4
    assert sum(summary[k] for k in ("landed", "holding", "aborted", "crashed", "error")) == 4
    assert summary["error"] == 0, [o.traceback for _, o in runs.values()]
    outcomes = [o for _, o in runs.values()]
    # the surviving or the new worker flew what was left after the kill, none was lost. A run w0
    # finished just before its death may still be stored just after it (its result was in flight
    # to the client), but never later than that: a run takes seconds, and w0 flew nothing dead.
    stored_at = {o.case_id: (out / RUNS_DIR / f"{o.case_id}.parquet").stat().st_mtime for o in outcomes}
    late = [o for o in outcomes if stored_at[o.case_id] > t_kill]
    assert any(o.worker in ("w1", "w2") for o in late), [(o.case_id, o.worker) for o in late]
    assert all(stored_at[o.case_id] < t_kill + 2.0 for o in late if o.worker == "w0"), stored_at
    for case, o in runs.values():
        if o.outcome == "landed":  # the contact model's limits, checked from the stored figures
            assert o.touchdown_error_m < 0.25 and o.relative_speed_mps < 0.5
            assert math.hypot(o.touchdown_dx_m, o.touchdown_dy_m) == pytest.approx(
                o.touchdown_error_m, abs=1e-9
            )
        else:
            assert (out / "cases" / f"{case.case_id}.toml").is_file()
    assert summary["landed"] >= 1, text  # the cheap space is landable
    for name in ("report.md", "success_speed_wind.png", "touchdown_dispersion.png", "failure_modes.png"):
        assert (out / name).is_file()
    assert "Success rate" in (out / "report.md").read_text()


def test_a_killed_client_loses_nothing_resume_runs_the_rest_and_the_same_seed_gives_the_same_table(
    cluster: Cluster, campaign_a: tuple[Path, str, float], tmp_path: Path
) -> None:
    a_dir = campaign_a[0]
    b_dir = tmp_path / "b"
    proc = _campaign(cluster, b_dir, 4)
    t_end = time.monotonic() + 300
    while not list((b_dir / RUNS_DIR).glob("*.parquet")):
        assert proc.poll() is None, proc.communicate()[0]
        assert time.monotonic() < t_end
        time.sleep(0.1)
    proc.send_signal(signal.SIGKILL)  # the client dies mid-campaign
    proc.communicate(timeout=30)
    stored = read_parts(b_dir)  # whatever it stored is whole and readable
    assert 1 <= len(stored) < 4
    kept = {p.name: p.stat().st_mtime_ns for p in (b_dir / RUNS_DIR).glob("*.parquet")}
    r = _campaign(cluster, b_dir, 4)  # without --resume: refused, nothing touched
    text, _ = r.communicate(timeout=120)
    assert r.returncode == 2 and "pass --resume" in text
    r = _campaign(cluster, b_dir, 4, "--resume")
    text, _ = r.communicate(timeout=400)
    assert r.returncode in (0, 1), text
    assert f"{4 - len(stored)} runs to do ({len(stored)} stored)" in text
    for name, mtime in kept.items():
        assert (b_dir / RUNS_DIR / name).stat().st_mtime_ns == mtime
    a, b = read_parts(a_dir), read_parts(b_dir)
    assert sorted(b) == sorted(a)
    for cid in sorted(a):  # flown again, in other worker processes: the very same runs
        (ca, oa), (cb, ob) = a[cid], b[cid]
        assert ca == cb
        assert (oa.outcome, oa.cause, oa.replans, oa.replans_failed) == (
            ob.outcome,
            ob.cause,
            ob.replans,
            ob.replans_failed,
        )
        for f in ("touchdown_error_m", "relative_speed_mps", "t_end_s", "tracking_rmse_m", "max_tilt_deg"):
            va, vb = getattr(oa, f), getattr(ob, f)
            assert va == vb or (math.isnan(va) and math.isnan(vb)), (cid, f, va, vb)
    assert json.loads((b_dir / "summary.json").read_text())["runs"] == 4


def test_a_case_file_replays_the_run_exactly(campaign_a: tuple[Path, str, float], tmp_path: Path) -> None:
    out = campaign_a[0]
    runs = read_parts(out)
    case, stored = runs["c00001"]
    path = tmp_path / "c00001.toml"
    path.write_text(case.to_toml())
    assert load_case(path) == case
    r = subprocess.run(
        [str(BIN / "avc-lander"), "sim", "--case", str(path), "--out", str(tmp_path / "run.json")],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert r.returncode == (0 if stored.outcome == "landed" else 1), r.stdout + r.stderr
    d = json.loads((tmp_path / "run.json").read_text())
    assert d["outcome"] == stored.outcome and d["case_id"] == "c00001"
    for f in ("touchdown_error_m", "relative_speed_mps", "t_end_s"):
        v = getattr(stored, f)
        assert (d[f] is None and math.isnan(v)) or d[f] == v, (f, d[f], v)
