"""The Dask task wrapper and the progress line (no cluster needed)."""

from __future__ import annotations

import io

import pytest

from companion.campaign import adapter, runner
from companion.campaign.space import load_space, sample_cases
from companion.campaign.spec import RunOutcome
from planning.errors import InputError


def test_an_exception_inside_a_run_is_an_error_outcome_with_its_traceback(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    case = sample_cases(load_space(None), 1, seed=0)[0]

    def boom(c: object) -> RunOutcome:
        raise ZeroDivisionError("solver blew up")

    monkeypatch.setattr(adapter, "run_one", boom)
    out = runner.execute(case)
    assert out.outcome == "error" and out.cause == "error:ZeroDivisionError"
    assert out.case_id == case.case_id and out.spec_hash == case.spec_hash
    assert "solver blew up" in out.detail
    assert "Traceback" in out.traceback and "boom" in out.traceback
    assert out.worker  # hostname:pid outside a Dask worker


def test_progress_prints_a_line_per_run_with_the_live_success_rate() -> None:
    cases = sample_cases(load_space(None), 3, seed=0)
    buf = io.StringIO()
    p = runner.Progress(3, 1, 1, buf)  # one landed run already stored
    p.update(cases[1], RunOutcome(cases[1].case_id, "h", "crashed", "hit_ground", ""))
    p.update(cases[2], RunOutcome(cases[2].case_id, "h", "landed", "", "", touchdown_error_m=0.031))
    lines = buf.getvalue().splitlines()
    assert len(lines) == 2
    assert lines[0].startswith("[   2/3] c00001 crashed") and "success 1/2 (50 %)" in lines[0]
    assert "err 3.1 cm" in lines[1] and "success 2/3 (67 %)" in lines[1]


@pytest.mark.parametrize("address", ["tcp://", "http://host:8786", "tcp://host", "localhost"])
def test_a_bad_scheduler_address_is_refused(address: str) -> None:
    with pytest.raises(InputError, match="must be local or tcp://HOST:PORT"):
        runner.check_scheduler(address)
    runner.check_scheduler("tcp://10.0.0.2:8786")
    runner.check_scheduler("local")


class _Tty(io.StringIO):
    def isatty(self) -> bool:
        return True


def test_progress_on_a_terminal_is_one_updating_line() -> None:
    cases = sample_cases(load_space(None), 2, seed=0)
    buf = _Tty()
    p = runner.Progress(2, 0, 0, buf)
    p.update(cases[0], RunOutcome(cases[0].case_id, "h", "landed", "", ""))
    assert "\n" not in buf.getvalue() and buf.getvalue().startswith("\r[" + "#" * 12 + "." * 12 + "] 1/2")
    assert "success 100.0 %" in buf.getvalue()
    p.update(cases[1], RunOutcome(cases[1].case_id, "h", "crashed", "hit_ground", ""))
    last = buf.getvalue().split("\r")[-1]
    assert last.startswith("[" + "#" * 24 + "] 2/2") and "success  50.0 %" in last and "crashed 1" in last
    assert buf.getvalue().endswith("\n")
