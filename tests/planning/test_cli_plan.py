"""`avc-lander plan` end to end: the console script, PLAN.json contents, a failed plan's JSON."""

from __future__ import annotations

import json
import subprocess
import sys
from importlib import resources
from pathlib import Path

import numpy as np
import pytest

from companion.cli import main
from planning.planner import Planner
from planning.scenario import load_scenario, scenario_from_dict
from planning.scp import ScpProblem
from tests.planning.test_scenario import paper1_dict


def test_console_script_writes_plan_json_and_plot(tmp_path: Path) -> None:
    out, png = tmp_path / "plan.json", tmp_path / "plan.png"
    exe = Path(sys.executable).with_name("avc-lander")
    r = subprocess.run(
        [str(exe), "plan", "paper-1", "--out", str(out), "--plot", str(png)],
        capture_output=True,
        text=True,
        timeout=300,
        check=False,
    )
    assert r.returncode == 0, r.stderr
    assert "SCP 6-DoF  converged" in r.stdout
    d = json.loads(out.read_text())
    assert d["scenario"] == "paper-1"
    lc, scp = d["lc"], d["scp"]
    assert lc["status"] == "optimal" and abs(lc["lossless_gap"]) < 1e-5
    assert len(lc["t"]) == 20 and np.asarray(lc["position"]).shape == (20, 3)
    assert np.asarray(scp["state"]).shape == (20, 13) and np.asarray(scp["rotor_thrust"]).shape == (20, 4)
    assert scp["t"][9] == pytest.approx(scp["t_l"]) and scp["t"][-1] == pytest.approx(scp["t_f"])
    assert scp["iterations"] == len(scp["iteration_ms"])
    assert png.stat().st_size > 10_000 and png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_failed_plan_json_says_why(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    text = (resources.files("planning") / "scenarios" / "paper-1.toml").read_text()
    text = text.replace(
        'motion = "static"\nposition_m = [4.0, 4.0, 2.2]',
        'motion = "constant_velocity"\nposition_m = [4.0, 4.0, 2.2]\nvelocity_mps = [25.0, 0.0, 0.0]',
    )
    f = tmp_path / "runaway.toml"
    f.write_text(text)
    out = tmp_path / "plan.json"
    assert main(["plan", str(f), "--out", str(out)]) == 1
    scp = json.loads(out.read_text())["scp"]
    assert scp["status"] == "infeasible"
    assert "LC problem infeasible" in scp["message"]
    assert "infeasible" in capsys.readouterr().out


def test_time_integral_objective_gives_a_feasible_plan() -> None:
    d = paper1_dict()
    d["scp"]["objective"] = "time_integral"
    sc = scenario_from_dict(d)
    r = Planner(sc).plan(sc.start_state)
    assert r.plan.status == "converged", r.plan.message
    assert np.linalg.norm(r.plan.state[-1, 0:3] - sc.pad_position_m(r.plan.t_f_s)) < 1e-4
    assert r.scp.virtual_control_l1 <= sc.scp.eps_vc


def test_subproblem_is_compiled_once() -> None:
    """Iterations re-solve with new parameter values; CVXPY's compiled parameter program is reused."""
    sc = load_scenario("paper-3")
    planner = Planner(sc, backend="cvxpy")
    assert isinstance(planner.scp, ScpProblem)
    planner.plan(sc.start_state, max_iterations=1)
    prog = planner.scp.problem._cache.param_prog
    assert prog is not None
    r = planner.plan(sc.start_state)
    assert r.scp.iterations >= 3
    assert planner.scp.problem._cache.param_prog is prog
