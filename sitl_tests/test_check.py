"""`avc-lander check` against the mock over real UDP on loopback (subprocesses, free ports).

The mock answers PARAM_REQUEST_READ like PX4 (bytewise int32 parameters), TIMESYNC and streams
telemetry at PX4's onboard-link rates; the check must pass on a consistent setup and fail, naming
the row, when the configured hover thrust disagrees with the vehicle's MPC_THR_HOVER (either side
changed), and when nothing answers at all. Every subprocess is bounded and killed in ``finally``.
"""

from __future__ import annotations

import contextlib
import json
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest

from companion.launcher import free_udp_port, service_airframe_for

REPO = Path(__file__).resolve().parents[1]
# real UDP and subprocesses, but no flight: the check's rows hold beside busy processes, so these
# run with the numeric tests (conftest.py)
pytestmark = pytest.mark.shares_cores


def stop(proc: subprocess.Popen[bytes] | None) -> None:
    if proc is None or proc.poll() is not None:
        return
    proc.terminate()
    try:
        proc.wait(timeout=10)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait(timeout=10)


@contextlib.contextmanager
def mock(target_port: int, log: Path, *extra: str, duration_s: float = 100.0) -> Iterator[int]:
    """The mock sending to 127.0.0.1:target_port like PX4 SITL's onboard link; yields its bind port."""
    bind = free_udp_port()
    cmd = [
        sys.executable,
        "-m",
        "companion.cli",
        "mock",
        "--bind-host",
        "127.0.0.1",
        "--bind",
        str(bind),
        "--target",
        f"127.0.0.1:{target_port}",
        "--duration",
        str(duration_s),
        "--quiet",
        *extra,
    ]
    proc = None
    try:
        with log.open("w") as fh:
            proc = subprocess.Popen(cmd, cwd=REPO, stdout=fh, stderr=subprocess.STDOUT)
        yield bind
    finally:
        stop(proc)


def run_check_args(tmp_path: Path, *args: str, timeout_s: float = 180.0) -> tuple[int, str, dict]:
    """`avc-lander check ARGS --json FILE` as a subprocess: (exit status, output, the JSON)."""
    out = tmp_path / f"check-{len(list(tmp_path.glob('check-*.json')))}.json"
    cmd = [sys.executable, "-m", "companion.cli", "check", "--json", str(out), *args]
    r = subprocess.run(cmd, cwd=REPO, capture_output=True, text=True, timeout=timeout_s)
    data = json.loads(out.read_text()) if out.exists() else {}
    return r.returncode, r.stdout + r.stderr, data


def run_check(port: int, tmp_path: Path, *extra: str, timeout_s: float = 180.0) -> tuple[int, str, dict]:
    return run_check_args(
        tmp_path, "--connect", f"udpin://127.0.0.1:{port}", "--timeout", "20", *extra, timeout_s=timeout_s
    )


# the tests whose point is one row (not the rates, which the full check of
# test_check_passes_on_the_mock measures over the default 3 s) listen for the shortest window
# that still measures every row (1 s at least; on loopback 1.5 s gives 150 ATTITUDE samples)
SHORT_LISTEN = ("--listen", "1.5")


def rows_named(data: dict, part: str) -> list[dict]:
    return [r for r in data["rows"] if part in r["name"]]


def write_config(tmp_path: Path, text: str) -> Path:
    p = tmp_path / "config.toml"
    p.write_text(text)
    return p


@pytest.mark.sitl
@pytest.mark.timeout(240)
def test_check_passes_on_the_mock(tmp_path: Path) -> None:
    """Full check, planner included; a consistent vehicle: the service models the airframe the
    mock's default profile flies (px4-sih: SIH's 1 kg on four 5 N rotors, so it hovers at
    9.81 / 20 = 0.49 and the full thrust covers the plan; PX4's MPC_THR_HOVER says 0.5)."""
    port = free_udp_port()
    cfg = write_config(tmp_path, f'[vehicle]\nairframe = "{service_airframe_for(())}"\nhover_thrust = 0.49\n')
    with mock(port, tmp_path / "mock.log"):
        rc, out, data = run_check(port, tmp_path, "--config", str(cfg))
    assert rc == 0, out
    assert data["ok"] is True
    assert "READY: nothing blocks a flight" in out
    statuses = {r["name"]: r["status"] for r in data["rows"]}
    assert not [n for n, s in statuses.items() if s == "FAIL"]
    # what must really have been measured over the link, not defaulted
    assert rows_named(data, "MPC_THR_HOVER")[0]["found"] == "0.500 (config 0.490)"
    assert rows_named(data, "onboard link")[0]["found"] == "MAV_1: TELEM2/Onboard"
    assert rows_named(data, "COM_OF_LOSS_T")[0]["found"] == "1.00 s"
    att = rows_named(data, "vehicle attitude rate")[0]
    assert att["status"] == "OK" and float(att["found"].split()[0]) > 50.0  # mock: ATTITUDE 100 Hz
    assert rows_named(data, "carrier in vehicle frame")[0]["status"] == "OK"
    assert rows_named(data, "round trip (TIMESYNC)")[0]["found"].endswith("samples)")
    assert rows_named(data, "first plan thrust")[0]["status"] == "OK"
    for sid in (1, 2):  # one sender per system id, nothing lost on loopback
        seq = rows_named(data, f"packet sequence (system {sid})")[0]
        assert seq["status"] == "OK" and seq["found"].startswith("0.0% lost, 0 duplicated, 0 out of order")
    assert rows_named(data, "replan time")  # the planner really ran


@pytest.mark.sitl
@pytest.mark.timeout(240)
@pytest.mark.parametrize(
    ("config_hover", "mock_hover"), [(0.7, None), (0.5, 0.3)], ids=["config-wrong", "vehicle-wrong"]
)
def test_check_fails_on_hover_thrust_mismatch(
    tmp_path: Path, config_hover: float, mock_hover: float | None
) -> None:
    port = free_udp_port()
    cfg = write_config(
        tmp_path, f'[vehicle]\nhover_thrust = {config_hover}\nairframe = "{service_airframe_for(())}"\n'
    )
    extra = ("--hover-thrust", str(mock_hover)) if mock_hover is not None else ()
    with mock(port, tmp_path / "mock.log", *extra):
        rc, out, data = run_check(port, tmp_path, "--config", str(cfg), "--skip-planner", *SHORT_LISTEN)
    assert rc == 1, out
    assert "NOT READY" in out
    bad = [r for r in data["rows"] if r["status"] == "FAIL"]
    assert [r["name"] for r in bad] == ["MPC_THR_HOVER vs configured hover thrust"], out
    px4_value = 0.5 if mock_hover is None else mock_hover
    assert bad[0]["found"] == f"{px4_value:.3f} (config {config_hover:.3f})"
    assert f"hover_thrust_normalized = {px4_value:.2f}" in bad[0]["fix"]
    assert "MPC_THR_HOVER vs configured hover thrust" in out and "-> fix:" in out


@pytest.mark.sitl
@pytest.mark.timeout(120)
def test_check_reads_the_carrier_on_a_link_of_its_own(tmp_path: Path) -> None:
    """PX4 SITL's two-instance layout (issue "Land on genuine PX4"): the carrier on a port of its
    own. With --carrier-connect its rows are measured there (and pass); without, the check says
    the carrier is missing and how to give it its link."""
    port, carrier_port = free_udp_port(), free_udp_port()
    cfg = write_config(tmp_path, f'[vehicle]\nairframe = "{service_airframe_for(())}"\nhover_thrust = 0.49\n')
    own = ("--carrier-target", f"127.0.0.1:{carrier_port}")
    with mock(port, tmp_path / "mock.log", *own):
        rc, out, data = run_check(
            port,
            tmp_path,
            "--config",
            str(cfg),
            "--skip-planner",
            "--carrier-connect",
            f"udpin://127.0.0.1:{carrier_port}",
            *SHORT_LISTEN,
        )
    assert rc == 0, out
    assert f"carrier 2 on udpin://127.0.0.1:{carrier_port}" in out
    assert rows_named(data, "carrier HEARTBEAT")[0]["status"] == "OK"
    assert rows_named(data, "carrier in vehicle frame")[0]["status"] == "OK"
    assert float(rows_named(data, "carrier position rate")[0]["found"].split()[0]) > 20.0
    seq = rows_named(data, "packet sequence (system 2)")[0]
    assert seq["status"] == "OK" and seq["found"].startswith("0.0% lost"), out
    with mock(port, tmp_path / "mock2.log", *own):
        rc, out, data = run_check(port, tmp_path, "--config", str(cfg), "--skip-planner", *SHORT_LISTEN)
    assert rc == 1, out
    hb = rows_named(data, "carrier HEARTBEAT")[0]
    assert hb["status"] == "FAIL" and "--carrier-connect" in hb["fix"]
    rc, out, _ = run_check(port, tmp_path, "--carrier-connect", f"udpin://127.0.0.1:{port}")
    assert rc == 2 and "the same link as --connect" in out


@pytest.mark.sitl
@pytest.mark.timeout(60)
def test_check_fails_without_px4(tmp_path: Path) -> None:
    port = free_udp_port()
    rc, out, data = run_check(port, tmp_path, "--skip-planner", "--timeout", "1.5")
    assert rc == 1, out
    hb = rows_named(data, "autopilot HEARTBEAT")[0]
    assert hb["status"] == "FAIL" and "none in" in hb["found"]
    assert not rows_named(data, "MPC_THR_HOVER")  # nothing to ask


@pytest.mark.sitl
@pytest.mark.timeout(60)
def test_check_bad_input_is_one_line_exit_2(tmp_path: Path) -> None:
    rc, out, _ = run_check(free_udp_port(), tmp_path, "--listen", "-1")
    assert rc == 2 and "--listen -1" in out
    bad = write_config(tmp_path, "[vehicle]\nhover_thrust = 2.0\n")
    rc, out, _ = run_check(free_udp_port(), tmp_path, "--config", str(bad))
    assert rc == 2 and "vehicle.hover_thrust = 2.0" in out and "Traceback" not in out


@pytest.mark.sitl
@pytest.mark.timeout(120)
def test_check_detects_two_senders_with_one_system_id(tmp_path: Path) -> None:
    """Two mocks (each system 1 and 2) sending to one port: the MAVLink sequence numbers
    interleave and the check blocks, naming the system ids."""
    port = free_udp_port()
    with mock(port, tmp_path / "mock-a.log"), mock(port, tmp_path / "mock-b.log", "--seed", "7"):
        rc, out, data = run_check(port, tmp_path, "--skip-planner", *SHORT_LISTEN)
    assert rc == 1, out
    for sid in (1, 2):
        r = rows_named(data, f"packet sequence (system {sid})")[0]
        assert r["status"] == "FAIL" and f"two senders use system id {sid}" in r["fix"], out
