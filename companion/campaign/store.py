"""``DIR/runs.parquet/``: one parquet part file per finished run, written atomically.

A part is written by the client as soon as its run comes back (temporary name, then ``os.replace``),
so a crash of the client or of a worker loses at most the runs in flight; a reader (pyarrow,
pandas, polars, DuckDB: ``read_parquet('DIR/runs.parquet')``) sees whole parts only. A row is the
case's fields followed by the outcome's; tuples are stored as JSON text.
"""

from __future__ import annotations

import dataclasses
import json
import os
from pathlib import Path
from typing import Any

from companion.campaign.spec import CaseSpec, RunOutcome, case_from_dict
from planning.errors import InputError

RUNS_DIR = "runs.parquet"
_OUTCOME_FIELDS = [f for f in dataclasses.fields(RunOutcome) if f.name != "case_id"]


def _pa_type(type_name: str) -> Any:
    import pyarrow as pa

    return {"float": pa.float64(), "int": pa.int64(), "bool": pa.bool_()}.get(type_name, pa.string())


def schema() -> Any:
    """The row schema (fixed: every part has the same columns and types)."""
    import pyarrow as pa

    cols = [pa.field(f.name, _pa_type(str(f.type))) for f in dataclasses.fields(CaseSpec)]
    cols += [pa.field(f.name, _pa_type(str(f.type))) for f in _OUTCOME_FIELDS]
    return pa.schema(cols)


def to_row(case: CaseSpec, out: RunOutcome) -> dict[str, Any]:
    row: dict[str, Any] = dataclasses.asdict(case)
    for f in _OUTCOME_FIELDS:
        v = getattr(out, f.name)
        row[f.name] = json.dumps(list(v)) if isinstance(v, tuple) else v
    return row


def from_row(row: dict[str, Any]) -> tuple[CaseSpec, RunOutcome]:
    names = {f.name for f in dataclasses.fields(CaseSpec)}
    case = case_from_dict({k: v for k, v in row.items() if k in names}, "row")
    kw: dict[str, Any] = {"case_id": case.case_id}
    for f in _OUTCOME_FIELDS:
        v = row[f.name]
        kw[f.name] = tuple(json.loads(v)) if str(f.type).startswith("tuple") else v
    return case, RunOutcome(**kw)


def part_path(out_dir: Path, case_id: str) -> Path:
    return out_dir / RUNS_DIR / f"{case_id}.parquet"


def write_part(out_dir: Path, case: CaseSpec, out: RunOutcome) -> Path:
    """Write one run's row (atomically: readers never see half a file)."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    path = part_path(out_dir, case.case_id)
    path.parent.mkdir(parents=True, exist_ok=True)
    table = pa.Table.from_pylist([to_row(case, out)], schema=schema())
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")  # dot: parquet readers skip it
    pq.write_table(table, tmp)
    os.replace(tmp, path)
    return path


def read_parts(out_dir: Path) -> dict[str, tuple[CaseSpec, RunOutcome]]:
    """Every stored run by case id (empty when there is none)."""
    import pyarrow.parquet as pq

    d = out_dir / RUNS_DIR
    if not d.is_dir():
        return {}
    runs = {}
    for p in sorted(d.glob("*.parquet")):
        try:
            rows = pq.read_table(p).to_pylist()
        except Exception as exc:  # a part we did not write (or a damaged disk): say which
            raise InputError(f"{p}: not a readable run part ({type(exc).__name__}: {exc})") from None
        if len(rows) != 1:
            raise InputError(f"{p}: a run part holds one row, this one {len(rows)}")
        case, out = from_row(rows[0])
        runs[case.case_id] = (case, out)
    return runs
