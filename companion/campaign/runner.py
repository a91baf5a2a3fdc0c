"""The campaign on Dask: cases out to workers, outcomes back into ``DIR/runs.parquet`` as they finish.

``--scheduler local`` starts a :class:`distributed.LocalCluster` (K worker processes, one thread
each: the solvers are single-threaded and hold the GIL); ``tcp://HOST:PORT`` connects to a running
``dask scheduler`` whose ``dask worker`` processes have avc-lander installed. A worker that dies
mid-run is Dask's to handle (its tasks go to another worker); an exception inside a run comes back
as an ``error`` outcome with its traceback, so no run is ever lost. Only the client writes files.
"""

from __future__ import annotations

import dataclasses
import json
import os
import re
import socket
import sys
import time
import traceback
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TextIO

from companion.campaign.spec import CaseSpec, RunOutcome
from companion.campaign.store import read_parts, write_part
from planning.errors import InputError

_TCP = re.compile(r"^tcp://[A-Za-z0-9_.\-\[\]:]+:\d{1,5}$")


def _worker_name() -> str:
    try:
        from distributed import get_worker

        w = get_worker()
        return str(w.name)
    except (ImportError, ValueError):
        return f"{socket.gethostname()}:{os.getpid()}"


def execute(case: CaseSpec) -> RunOutcome:
    """The Dask task: ``run_one(case)``, an exception turned into an ``error`` outcome."""
    from companion.campaign import adapter

    t0 = time.perf_counter()
    try:
        out = adapter.run_one(case)
    except Exception as exc:  # a bug or a solver blow-up is a result of the campaign, not a lost run
        out = RunOutcome(
            case_id=case.case_id,
            spec_hash=case.spec_hash,
            outcome="error",
            cause=f"error:{type(exc).__name__}",
            detail=str(exc)[:300],
            wall_s=time.perf_counter() - t0,
            traceback=traceback.format_exc(),
        )
    return dataclasses.replace(out, worker=_worker_name())


def check_scheduler(address: str) -> None:
    if address != "local" and not _TCP.match(address):
        raise InputError(f"--scheduler = {address!r}: must be local or tcp://HOST:PORT")


class Progress:
    """One updating line on a TTY (bar, done/total, live success rate, ETA); else a line per run."""

    def __init__(self, total: int, done_before: int, landed_before: int, stream: TextIO) -> None:
        self.total = total
        self.done = done_before
        self.landed = landed_before
        self.crashed = 0
        self.stream = stream
        self.tty = bool(getattr(stream, "isatty", lambda: False)())
        self.t0 = time.monotonic()
        self.new = 0

    def update(self, case: CaseSpec, out: RunOutcome) -> None:
        self.done += 1
        self.new += 1
        self.landed += out.outcome == "landed"
        self.crashed += out.outcome == "crashed"
        rate = 100.0 * self.landed / self.done
        el = time.monotonic() - self.t0
        eta = el / self.new * (self.total - self.done)
        if self.tty:
            n = 24
            k = int(n * self.done / self.total)
            self.stream.write(
                f"\r[{'#' * k}{'.' * (n - k)}] {self.done}/{self.total}  success {rate:5.1f} %"
                f"  crashed {self.crashed}  ETA {eta:5.0f} s "
            )
            if self.done == self.total:
                self.stream.write("\n")
        else:
            err = (
                f"{100 * out.touchdown_error_m:.1f} cm"
                if out.touchdown_error_m == out.touchdown_error_m
                else "-"
            )
            self.stream.write(
                f"[{self.done:>4}/{self.total}] {case.case_id} {out.outcome:<8} {out.cause or '':<24}"
                f" err {err:<8} success {self.landed}/{self.done} ({rate:.0f} %)  {out.worker}\n"
            )
        self.stream.flush()


@dataclass(frozen=True)
class CampaignRun:
    """What :func:`run_campaign` did: the cases, their stored results, how many ran now."""

    cases: tuple[CaseSpec, ...]
    results: dict[str, tuple[CaseSpec, RunOutcome]]
    executed: int
    wall_s: float
    scheduler: str
    workers: int


def _client(scheduler: str, workers: int) -> tuple[Any, Any]:
    from distributed import Client, LocalCluster

    if scheduler == "local":
        cluster = LocalCluster(
            n_workers=workers, threads_per_worker=1, processes=True, dashboard_address=None
        )
        return Client(cluster), cluster
    try:
        return Client(scheduler, timeout="15s"), None
    except (OSError, TimeoutError) as exc:
        raise InputError(f"--scheduler = {scheduler}: cannot reach it ({exc})") from None


def run_campaign(
    cases: list[CaseSpec],
    out_dir: Path,
    *,
    scheduler: str = "local",
    workers: int = 2,
    resume: bool = False,
    stream: TextIO | None = None,
    on_result: Callable[[CaseSpec, RunOutcome], None] | None = None,
) -> CampaignRun:
    """Run every case not already stored in ``out_dir`` and store each outcome as it arrives."""
    from distributed import as_completed

    check_scheduler(scheduler)
    stream = stream or sys.stdout
    stored = read_parts(out_dir)
    if stored and not resume:
        raise InputError(
            f"--out {out_dir}: holds {len(stored)} runs already: pass --resume to continue it,"
            " or another --out"
        )
    by_id = {c.case_id: c for c in cases}
    for cid, (case, _) in stored.items():
        if cid in by_id and case.spec_hash != by_id[cid].spec_hash:
            raise InputError(
                f"--resume: {out_dir}/runs.parquet/{cid}.parquet was made from another space, seed or"
                " profile than this command's: use another --out"
            )
    todo = [c for c in cases if c.case_id not in stored]
    results = {cid: stored[cid] for cid in by_id if cid in stored}
    t0 = time.monotonic()
    used_workers = workers
    if todo:
        client, cluster = _client(scheduler, workers)
        try:
            used_workers = len(client.scheduler_info().get("workers", {})) or workers
            stream.write(
                f"campaign: {len(todo)} runs to do ({len(results)} stored) on {scheduler}"
                f" ({used_workers} workers)\n"
            )
            progress = Progress(
                len(results) + len(todo),
                len(results),
                sum(o.outcome == "landed" for _, o in results.values()),
                stream,
            )
            keys = [f"avc-lander-run-{c.case_id}-{c.spec_hash}" for c in todo]
            futures = client.map(execute, todo, key=keys, pure=False)
            case_of = {f.key: c for f, c in zip(futures, todo, strict=True)}
            for fut in as_completed(futures):
                case = case_of[fut.key]
                try:
                    out: RunOutcome = fut.result()
                except Exception as exc:  # e.g. KilledWorker: the run kills every worker it meets
                    out = RunOutcome(
                        case_id=case.case_id,
                        spec_hash=case.spec_hash,
                        outcome="error",
                        cause=f"error:{type(exc).__name__}",
                        detail=str(exc)[:300],
                        traceback="".join(traceback.format_exception(exc)),
                    )
                write_part(out_dir, case, out)
                results[case.case_id] = (case, out)
                progress.update(case, out)
                if on_result is not None:
                    on_result(case, out)
        finally:
            client.close()
            if cluster is not None:
                cluster.close()
    ordered = {c.case_id: results[c.case_id] for c in cases}
    return CampaignRun(tuple(cases), ordered, len(todo), time.monotonic() - t0, scheduler, used_workers)


def write_meta(out_dir: Path, meta: dict[str, Any]) -> None:
    out_dir.mkdir(parents=True, exist_ok=True)
    (out_dir / "campaign.json").write_text(json.dumps(meta, indent=1))
