"""Output files are checked before a flight: a report that cannot be written would lose its record."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from companion.cmd_run import check_output_path
from planning.errors import InputError


def test_a_missing_folder_is_named_with_its_option(tmp_path: Path) -> None:
    with pytest.raises(InputError, match=r"--tlog .*: folder .*nope does not exist"):
        check_output_path("--tlog", str(tmp_path / "nope" / "x.tlog"))
    with pytest.raises(InputError, match=r"--report .*: is a folder"):
        check_output_path("--report", str(tmp_path))
    check_output_path("--report", str(tmp_path / "R.json"))  # a new file in a folder that exists
    check_output_path("--report", "R.json")  # the working folder
    check_output_path("--trace", None)
    assert not (tmp_path / "R.json").exists()  # checking writes nothing


@pytest.mark.parametrize("command", ["run", "demo"])
def test_run_and_demo_refuse_before_flying(tmp_path: Path, command: str) -> None:
    argv = [sys.executable, "-m", "companion.cli", command, "--tlog", str(tmp_path / "no" / "x.tlog")]
    if command == "run":
        argv += ["--connect", "udpin://127.0.0.1:1"]
    p = subprocess.run(argv, capture_output=True, text=True, timeout=60)
    assert p.returncode == 2, p.stdout + p.stderr
    assert f"--tlog {tmp_path / 'no' / 'x.tlog'}: folder {tmp_path / 'no'} does not exist" in p.stderr
    assert "Traceback" not in p.stderr


def test_replay_refuses_a_negative_compute_time_naming_the_option() -> None:
    log = Path(__file__).resolve().parents[2] / "sitl_tests" / "data" / "px4_sih_static_landing.tlog"
    argv = [sys.executable, "-m", "companion.cli", "replay", str(log), "--compute-ms", "-5"]
    p = subprocess.run(argv, capture_output=True, text=True, timeout=60)
    assert p.returncode == 2, p.stdout + p.stderr
    assert "--compute-ms -5.0: must be in [0, 10000]" in p.stderr
    assert "Traceback" not in p.stderr


def test_run_refuses_an_attitude_gain_out_of_px4s_range() -> None:
    argv = [sys.executable, "-m", "companion.cli", "run", "--connect", "udpin://127.0.0.1:1"]
    p = subprocess.run([*argv, "--attitude-p-gain", "0.5"], capture_output=True, text=True, timeout=60)
    assert p.returncode == 2, p.stdout + p.stderr
    assert "--attitude-p-gain 0.5: must be in [1, 12]" in p.stderr
    assert "Traceback" not in p.stderr


def test_demo_refuses_a_bad_config_naming_the_field_before_starting_anything(tmp_path: Path) -> None:
    cfg = tmp_path / "bad.toml"
    cfg.write_text("[rates]\nreplan_budget_s = -1\n")
    argv = [sys.executable, "-m", "companion.cli", "demo", "--config", str(cfg), "--timeout", "5"]
    p = subprocess.run(argv, capture_output=True, text=True, timeout=60)
    assert p.returncode == 2, p.stdout + p.stderr
    assert "rates.replan_budget_s" in p.stderr
    assert "Traceback" not in p.stderr and "mock on" not in p.stdout


def test_demo_refuses_a_bad_ground_station_address_or_workdir_before_starting_anything(
    tmp_path: Path,
) -> None:
    argv = [sys.executable, "-m", "companion.cli", "demo", "--timeout", "5"]
    p = subprocess.run(
        [*argv, "--gcs-target", "127.0.0.1:notaport"], capture_output=True, text=True, timeout=60
    )
    assert p.returncode == 2, p.stdout + p.stderr
    assert "--gcs-target 127.0.0.1:notaport: '127.0.0.1:notaport': expected HOST:PORT" in p.stderr
    assert "Traceback" not in p.stderr and "mock on" not in p.stdout
    blocker = tmp_path / "a-file"
    blocker.write_text("")
    p = subprocess.run([*argv, "--workdir", str(blocker / "w")], capture_output=True, text=True, timeout=60)
    assert p.returncode == 2, p.stdout + p.stderr
    assert f"--workdir {blocker / 'w'}: " in p.stderr
    assert "Traceback" not in p.stderr and "mock on" not in p.stdout
