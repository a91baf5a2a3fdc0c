"""`avc-lander bench` end to end on one case: BENCH.json holds ours and the baseline side by side.

Figures are not asserted (speed lives in bench/, not in tests); the structure and the facts that
do not depend on the machine are: both paths take the same SCP iterations on the same problem, and
every warm replan of the landing is usable.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from companion.cli import main


@pytest.mark.slow
def test_bench_writes_ours_beside_the_baseline(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "bench.json"
    rc = main(
        ["bench", "--repeat", "2", "--cases", "paper-1", "--no-nmpc", "--no-compile", "--out", str(out)]
    )
    assert rc == 0
    d = json.loads(out.read_text())
    case = d["cases"]["paper-1"]
    assert case["scp_iterations"] == case["baseline"]["scp_iterations"] == 4  # the paper's Table I count
    assert case["scp_iteration_ms"]["n"] == case["baseline"]["scp_iteration_ms"]["n"] == 8
    assert case["iteration_ratio_p50"] > 0
    # Clarabel's interior-point iterations, per solved subproblem, for both paths (the same problem:
    # about as many iterations; the per-iteration cost is where the two differ)
    ours, base = case["interior_point_iterations"], case["baseline"]["interior_point_iterations"]
    assert ours["n"] == base["n"] == 8
    assert 5 <= ours["p50"] <= 60 and 5 <= base["p50"] <= 60, (ours, base)
    assert 0.7 <= ours["p50"] / base["p50"] <= 1.4, (ours, base)
    assert case["iterations_by_init"] == {"lc": 4, "straight": 4, "zero": 5}
    for label, rep in d["replans"].items():
        assert rep["replans"] > 10, label
        assert rep["usable"] == rep["replans"], label
        assert rep["virtual_control_l1_max"] <= 1e-4, label
    text = capsys.readouterr().out
    assert "paper-1" in text and "ratio" in text and "warm replans" in text


def test_bench_rejects_a_zero_repeat(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["bench", "--repeat", "0", "--no-nmpc"]) == 2
    assert "--repeat = 0: must be >= 1" in capsys.readouterr().err


@pytest.mark.slow
def test_bench_times_the_nmpc_the_service_flies(tmp_path: Path) -> None:
    """The NMPC figure is the compiled linearization (what `run` flies, where gcc is found), with
    CasADi's virtual machine beside it; --no-compile times and names the interpreted one alone.
    The compiled run is a process of its own: compiling the SCP discretization in this one would
    change what later tests in it find (planning.discretization keeps what it compiled)."""
    import shutil
    import subprocess
    import sys

    out = tmp_path / "bench.json"
    args = ["bench", "--repeat", "1", "--cases", "paper-1", "--no-replans", "--out", str(out)]
    p = subprocess.run(
        [sys.executable, "-m", "companion.cli", *args], capture_output=True, text=True, timeout=600
    )
    assert p.returncode == 0, p.stdout + p.stderr
    d = json.loads(out.read_text())
    compiled = shutil.which("gcc") is not None or shutil.which("cc") is not None
    assert d["nmpc_status"].startswith("nmpc compiled" if compiled else "nmpc interpreted"), d["nmpc_status"]
    for key in ("nmpc_ms", "nmpc_interpreted_ms"):
        assert d[key]["ticks"] == 200 and d[key]["fallbacks"] == 0, (key, d[key])
        assert 0.0 < d[key]["p50"] <= d[key]["p99"], (key, d[key])
    assert d["nmpc_status"] in p.stdout
    # the compiled ticks again at the service's 50 Hz, sleeping between them as its loop does
    paced = d["nmpc_paced_ms"]
    assert paced["ticks"] == 100 and paced["fallbacks"] == 0 and paced["pace_s"] == 0.02, paced
    assert 0.0 < paced["p50"] <= paced["p99"] and "paced at 50 Hz" in p.stdout
    assert main([*args[:-2], "--no-compile", "--out", str(out)]) == 0
    d = json.loads(out.read_text())
    assert d["nmpc_status"] == "nmpc interpreted (--no-compile)" and "nmpc_interpreted_ms" not in d
