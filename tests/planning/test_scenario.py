"""Scenario loading: shipped cases read as NOTES.md says; bad files give one clear message."""

from __future__ import annotations

import copy
import math
import tomllib
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from companion.cli import main
from planning.errors import InputError
from planning.scenario import list_scenarios, load_scenario, scenario_from_dict


def paper1_dict() -> dict[str, Any]:
    text = (resources.files("planning") / "scenarios" / "paper-1.toml").read_text()
    return copy.deepcopy(tomllib.loads(text))


def test_shipped_scenarios_are_the_papers_tables() -> None:
    assert list_scenarios() == ["paper-1", "paper-2", "paper-3", "paper-4"]
    s1 = load_scenario("paper-1")
    assert s1.params.mass_kg == 0.68 and s1.params.rotor_thrust_max_n == 5.0  # 20 N collective / 4
    assert np.allclose(s1.pad_position_m(0.0), [4.0, 4.0, 2.2])
    assert (s1.n_nodes, s1.l_node) == (20, 10)
    assert np.allclose(load_scenario("paper-2").pad_position_m(0.0), [1.0, 1.2, 4.2])
    assert np.allclose(load_scenario("paper-3").start_state[0:3], [-0.5, 0.0, 0.3])
    s4 = load_scenario("paper-4")
    assert np.allclose(s4.start_state[0:3], [-1.5, 1.5, 0.5])
    # Table IV: p_f and v_f at the guessed t_f = 3.8 s lie on the carrier's circle
    assert np.allclose(s4.pad_position_m(3.8), [1.706, -0.708, 0.5], atol=2e-3)
    assert np.allclose(s4.pad_velocity_mps(3.8), [0.71, 0.70, 0.0], atol=1e-2)
    assert math.isclose(float(np.linalg.norm(s4.pad_velocity_mps(0.0))), 1.0)
    assert s4.terminal_attitude == "free" and s4.cone_angle_deg == 30.0


@pytest.mark.parametrize(
    ("path", "value", "message"),
    [
        (("landing", "cone_angle_deg"), 95, "landing.cone_angle_deg = 95: must be in (0, 90)"),
        (("vehicle", "mass_kg"), -1.0, "vehicle.mass_kg = -1: must be in (0, inf]"),
        (("vehicle", "rotor_thrust_max_n"), 1.5, "hover needs 1.67 N per rotor"),
        (("nodes", "l"), 25, "nodes.l = 25: must be in [2, 19]"),
        (("start", "position_m"), [1, 2], "start.position_m = [1, 2]: must be a list of 3 numbers"),
        (("carrier", "motion"), "orbit", "carrier.motion = 'orbit': must be one of static"),
        (("landing", "colour"), "red", "landing.colour: unknown key"),
        (("thrust_3dof", "max_n"), 6.0, "the weight 6.67 N must lie in (min_n, max_n)"),
        (("time", "t_l_guess_s"), 9.0, "time.t_l_guess_s = 9: must be < time.t_f_guess_s = 3.5"),
    ],
)
def test_bad_values_name_field_value_and_rule(path: tuple[str, str], value: Any, message: str) -> None:
    d = paper1_dict()
    d[path[0]][path[1]] = value
    with pytest.raises(InputError) as exc:
        scenario_from_dict(d)
    assert message in str(exc.value)


def test_missing_field_is_named() -> None:
    d = paper1_dict()
    del d["vehicle"]["inertia_kgm2"]
    with pytest.raises(InputError, match=r"vehicle\.inertia_kgm2: missing"):
        scenario_from_dict(d)


def test_cli_reports_malformed_toml_without_traceback(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    bad = tmp_path / "bad.toml"
    bad.write_text("[vehicle\nmass_kg = 1\n")
    assert main(["plan", str(bad)]) == 2
    err = capsys.readouterr().err
    assert "malformed TOML" in err and "Traceback" not in err
    assert len(err.strip().splitlines()) == 1


def test_cli_reports_out_of_range_value(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    text = (resources.files("planning") / "scenarios" / "paper-1.toml").read_text()
    f = tmp_path / "wide.toml"
    f.write_text(text.replace("cone_angle_deg = 45.0", "cone_angle_deg = 95"))
    assert main(["plan", str(f)]) == 2
    assert "landing.cone_angle_deg = 95: must be in (0, 90)" in capsys.readouterr().err


def test_unknown_scenario_name(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["plan", "paper-9"]) == 2
    assert "not a shipped name" in capsys.readouterr().err
