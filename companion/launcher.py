"""The mock + service launcher, written once (``avc-lander demo``, ``sitl_tests``, ``bench/``).

Command lines of ``avc-lander mock`` and ``avc-lander run --auto-start`` on loopback ports, a free
port, the wait for the service's ready file, and a polite stop (SIGINT, SIGTERM, SIGKILL). Light
at import time (no numerics).

Start order: the service first, the mock once the service's ``--ready-file`` exists
(:func:`wait_ready`). The mock's world (a circling carrier's phase, the gusts) starts at its own
start, so a mock started beside the service has run on by the service's start-up (2-4 s, more on
a busy machine) when the landing begins, and each run meets the carrier somewhere else; started
on the ready file, the landing begins where ``avc-lander sim`` begins it.
"""

from __future__ import annotations

import contextlib
import resource
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any


def free_udp_port() -> int:
    """A currently free loopback UDP port (bound and released; the OS does not reuse it at once)."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def cli_argv(*args: str) -> list[str]:
    """``avc-lander ARGS`` run by this interpreter."""
    return [sys.executable, "-m", "companion.cli", *args]


def mock_argv(scenario: str, target_port: int, bind_port: int, *extra: str) -> list[str]:
    """The mock on 127.0.0.1:``bind_port`` sending to 127.0.0.1:``target_port`` (quiet)."""
    return cli_argv(
        "mock",
        "--scenario",
        scenario,
        "--target",
        f"127.0.0.1:{target_port}",
        "--bind",
        str(bind_port),
        "--bind-host",
        "127.0.0.1",
        "--quiet",
        *extra,
    )


def service_argv(scenario: str, listen_port: int, report: str, timeout_s: float, *extra: str) -> list[str]:
    """The service listening on 127.0.0.1:``listen_port``, engaging by itself (``--auto-start``)."""
    return cli_argv(
        "run",
        "--connect",
        f"udpin://127.0.0.1:{listen_port}",
        "--scenario",
        scenario,
        "--auto-start",
        "--report",
        report,
        "--timeout",
        str(timeout_s),
        *extra,
    )


def mock_profile_of(mock_args: Sequence[str]) -> str:
    """The ``--profile`` of ``avc-lander mock`` arguments (the mock's own parser: same default,
    same spellings)."""
    import argparse

    from mav_link.mock.cli import add_arguments

    parser = argparse.ArgumentParser(add_help=False)
    add_arguments(parser)
    return str(parser.parse_known_args(list(mock_args))[0].profile)


def service_airframe_for(mock_args: Sequence[str]) -> str:
    """The airframe (``planning/airframes/``) the service models to fly the mock started with
    ``mock_args``: its profile's ``service_airframe`` ("" = the scenario's own vehicle). Modelling
    paper-4's drag-free 0.661 kg vehicle on SIH's 1 kg, dragged one does not land well (README,
    "Profiles")."""
    from mav_link.mock.profile import load_profile

    return load_profile(mock_profile_of(mock_args)).service_airframe


def service_attitude_p_gain_for(mock_args: Sequence[str]) -> float:
    """The ``vehicle.attitude_p_gain`` for the mock started with ``mock_args``: the MC_ROLL_P its
    profile flies (4.0 for SIH's, 6.5 for the ``ideal`` model). Flown with 4.0, the ideal mock's
    faster attitude loop got a lead 1.6x too long (paper-4, true state: 4.4 cm RMSE, 2.6 at 6.5)."""
    from mav_link.mock.profile import load_profile

    return load_profile(mock_profile_of(mock_args)).attitude_p_gain


def airframe_argv(mock_args: Sequence[str]) -> list[str]:
    """``avc-lander run`` arguments that model the vehicle of the mock of ``mock_args``:
    ``--attitude-p-gain G`` and ``--airframe NAME`` (none when its profile flies the scenario's own
    vehicle)."""
    airframe = service_airframe_for(mock_args)
    gain = ["--attitude-p-gain", f"{service_attitude_p_gain_for(mock_args):g}"]
    return gain + (["--airframe", airframe] if airframe else [])


def wait_ready(service: subprocess.Popen[Any], ready: Path, timeout_s: float) -> int | None:
    """Wait until the service has written its ready file (``avc-lander run --ready-file``):
    None; or until it has exited: its return code. A service that does neither within
    ``timeout_s`` is left to its own ``--timeout`` (None)."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        rc = service.poll()
        if rc is not None:
            return rc
        if ready.is_file():
            return None
        time.sleep(0.02)
    return None


def start_service_then_mock(
    service_cmd: list[str],
    mock_cmd: list[str],
    ready: Path,
    *,
    env: dict[str, str],
    service_out: Any = None,
    mock_out: Any = None,
    ready_timeout_s: float = 90.0,
    **service_popen: Any,
) -> tuple[subprocess.Popen[Any], subprocess.Popen[Any] | None]:
    """Start ``service_cmd`` with ``--ready-file ready`` added, wait for the file, then start
    ``mock_cmd``; returns (service, mock), mock None when the service exited first. ``*_out``:
    the processes' stdout and stderr (None: inherited); ``service_popen``: more ``Popen``
    arguments for the service (they win over ``service_out``). The caller stops both
    (:func:`stop_process`). A ``ready`` file left by an earlier run is removed first: it would
    start the mock before this service is ready."""
    ready.unlink(missing_ok=True)
    service = subprocess.Popen(
        [*service_cmd, "--ready-file", str(ready)],
        env=env,
        **{"stdout": service_out, "stderr": service_out, **service_popen},
    )
    try:
        if wait_ready(service, ready, ready_timeout_s) is not None:
            return service, None
        mock = subprocess.Popen(mock_cmd, env=env, stdout=mock_out, stderr=mock_out)
    except BaseException:  # Ctrl-C while waiting: nothing left running
        stop_process(service)
        raise
    return service, mock


@dataclass(frozen=True)
class QuietFlight:
    """What :func:`fly_quietly` measured: the service's return code (None: still running at the
    timeout, then stopped), wall time (s) and CPU time (s) of the service (with its planner worker,
    which it reaps) and of the mock."""

    rc: int | None
    wall_s: float
    service_cpu_s: float
    mock_cpu_s: float


def _children_cpu_s() -> float:
    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


def fly_quietly(
    service_cmd: list[str], mock_cmd: list[str], ready: Path, *, env: dict[str, str], timeout_s: float
) -> QuietFlight:
    """One landing, outputs discarded, started as :func:`start_service_then_mock` starts it: the
    service waited for at most ``timeout_s`` and stopped, then the mock. CPU times come from
    ``getrusage(RUSAGE_CHILDREN)`` after each has been reaped, so no other child of this process
    may end meanwhile (the benches' busy loops end after)."""
    cpu0 = _children_cpu_s()
    t0 = time.monotonic()
    svc, mock = start_service_then_mock(
        service_cmd, mock_cmd, ready, env=env, service_out=subprocess.DEVNULL, mock_out=subprocess.DEVNULL
    )
    rc: int | None = None
    try:
        rc = svc.wait(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        pass
    finally:
        stop_process(svc)
        wall = time.monotonic() - t0
        cpu_svc = _children_cpu_s() - cpu0
        if mock is not None:
            stop_process(mock)
    return QuietFlight(rc, wall, cpu_svc, _children_cpu_s() - cpu0 - cpu_svc)


def stop_process(p: subprocess.Popen[Any], timeout_s: float = 5.0) -> int | None:
    """SIGINT, then SIGTERM, then SIGKILL; returns the exit code."""
    for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGKILL):
        if p.poll() is not None:
            break
        with contextlib.suppress(ProcessLookupError):
            p.send_signal(sig)
        with contextlib.suppress(subprocess.TimeoutExpired):
            p.wait(timeout_s)
    return p.poll()
