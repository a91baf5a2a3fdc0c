"""Proof with a client nobody here wrote: MAVSDK 4.1.0 flies the mock like it flies PX4 SITL.

The mock runs as a subprocess (``python -m companion.cli mock``) on free loopback ports, sending to
the port MAVSDK listens on (``udpin://``), exactly like PX4 SITL's onboard link. MAVSDK discovers
the autopilot, reads position / attitude / flight mode, arms, starts OFFBOARD with attitude +
thrust, sees the vehicle climb in OFFBOARD; then its setpoint stream stops (the Offboard plugin is
destroyed, telemetry stays) and the mock must leave OFFBOARD for its failsafe after COM_OF_LOSS_T.
Every wait is bounded; the subprocess is always stopped in ``finally``.
"""

from __future__ import annotations

import asyncio
import contextlib
import signal
import subprocess
import sys
import time
from collections.abc import AsyncIterator, Awaitable, Callable
from pathlib import Path
from typing import Any, TypeVar

import pytest
from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
from mavsdk.asyncio.plugins.action import ActionAsync
from mavsdk.asyncio.plugins.offboard import Attitude, OffboardAsync, OffboardError
from mavsdk.asyncio.plugins.param import ParamAsync
from mavsdk.asyncio.plugins.telemetry import FlightMode, TelemetryAsync

from companion.launcher import free_udp_port

REPO = Path(__file__).resolve().parents[1]
T = TypeVar("T")


_free_udp_port = free_udp_port


async def _latest(gen: AsyncIterator[T], timeout_s: float) -> T:
    """First item of a MAVSDK subscription, bounded in time."""
    return await asyncio.wait_for(gen.__anext__(), timeout_s)


async def _until(
    probe: Callable[[], Awaitable[Any]], ok: Callable[[Any], bool], timeout_s: float, what: str
) -> Any:
    """Poll ``probe`` until ``ok(value)``; fail with the last value after ``timeout_s``."""
    deadline = time.monotonic() + timeout_s
    last: Any = None
    while time.monotonic() < deadline:
        with contextlib.suppress(TimeoutError):
            last = await asyncio.wait_for(probe(), 2.0)
            if ok(last):
                return last
        await asyncio.sleep(0.1)
    raise AssertionError(f"timed out after {timeout_s} s waiting for {what}; last value {last!r}")


@pytest.mark.sitl
@pytest.mark.asyncio
@pytest.mark.timeout(120)
async def test_mavsdk_flies_the_mock_and_sees_offboard_loss(tmp_path: Path) -> None:
    bind_port, mavsdk_port = _free_udp_port(), _free_udp_port()
    log_path = tmp_path / "mock.log"
    cmd = [
        sys.executable,
        "-m",
        "companion.cli",
        "mock",
        "--scenario",
        "paper-4",
        "--start-on-ground",
        "--bind-host",
        "127.0.0.1",
        "--bind",
        str(bind_port),
        "--target",
        f"127.0.0.1:{mavsdk_port}",
        "--duration",
        "110",
    ]
    with log_path.open("w") as log:
        proc = subprocess.Popen(cmd, cwd=REPO, stdout=log, stderr=subprocess.STDOUT)
    mavsdk: Mavsdk | None = None
    try:
        mavsdk = Mavsdk(Configuration.create_with_component_type(ComponentType.COMPANION_COMPUTER))
        await mavsdk.add_any_connection(f"udpin://127.0.0.1:{mavsdk_port}")

        async def lander() -> Any:
            for s in await mavsdk.get_systems():
                if await s.get_system_id() == 1 and await s.has_autopilot():
                    return s
            return None

        system = await _until(lander, lambda s: s is not None, 20.0, "the autopilot, system 1")
        await _until(system.is_connected, bool, 10.0, "MAVSDK to call the system connected")
        tel = TelemetryAsync(system)
        action = ActionAsync(system)

        # reads: position (GLOBAL_POSITION_INT at PX4's SITL origin), attitude, flight mode
        pos = await _latest(tel.subscribe_position(), 10.0)
        assert pos.latitude_deg == pytest.approx(47.3977459, abs=1e-3)
        assert pos.longitude_deg == pytest.approx(8.5455930, abs=1e-3)
        assert abs(pos.relative_altitude_m) < 0.2  # on the ground at home
        att = await _latest(tel.subscribe_attitude_euler(), 10.0)
        assert abs(att.roll_deg) < 2.0 and abs(att.pitch_deg) < 2.0
        mode = await _latest(tel.subscribe_flight_mode(), 10.0)
        assert mode == FlightMode.HOLD  # PX4 boots in AUTO.LOITER
        assert not await _latest(tel.subscribe_armed(), 5.0)
        # local NED as PX4 sends it: paper-4 starts at ENU (-1.5, 1.5) = north 1.5, east -1.5
        pv = await _latest(tel.subscribe_position_velocity_ned(), 10.0)
        assert pv.position.north_m == pytest.approx(1.5, abs=0.1)
        assert pv.position.east_m == pytest.approx(-1.5, abs=0.1)
        assert att.yaw_deg == pytest.approx(90.0, abs=2.0)  # planner yaw 0 (east) = PX4 heading 90
        # parameters over PARAM_REQUEST_READ, int32 bytewise-encoded as PX4 does
        param = ParamAsync(system)
        assert await asyncio.wait_for(param.get_param_float("COM_OF_LOSS_T"), 10.0) == 1.0
        assert await asyncio.wait_for(param.get_param_int("NAV_RCL_ACT"), 10.0) == 2
        assert await asyncio.wait_for(param.get_param_int("MAV_1_CONFIG"), 10.0) == 102
        # the carrier is a second autopilot on the same link
        ids = {await s.get_system_id() for s in await mavsdk.get_systems() if await s.has_autopilot()}
        assert ids == {1, 2}

        await action.arm()
        await _until(lambda: _latest(tel.subscribe_armed(), 3.0), bool, 10.0, "armed")

        # OFFBOARD with attitude + thrust: MAVSDK streams the setpoint at 20 Hz by itself
        offboard = OffboardAsync(system)
        await offboard.set_attitude(Attitude(0.0, 0.0, 0.0, 0.65))

        async def start_offboard() -> bool:
            try:
                await offboard.start()
            except OffboardError:  # like PX4: refused until the stream has been running
                return False
            return True

        await _until(start_offboard, bool, 10.0, "OFFBOARD accepted once setpoints stream")
        await _until(
            lambda: _latest(tel.subscribe_flight_mode(), 3.0),
            lambda m: m == FlightMode.OFFBOARD,
            10.0,
            "flight mode OFFBOARD",
        )
        climbed = await _until(
            lambda: _latest(tel.subscribe_position(), 3.0),
            lambda p: p.relative_altitude_m > 2.0,
            10.0,
            "a climb above 2 m",
        )
        assert await _latest(tel.subscribe_in_air(), 5.0)
        # level hover thrust: after a 1 s dwell still OFFBOARD, still higher
        await offboard.set_attitude(Attitude(0.0, 0.0, 0.0, 0.5))
        await asyncio.sleep(1.0)
        assert await _latest(tel.subscribe_flight_mode(), 5.0) == FlightMode.OFFBOARD
        assert (
            await _latest(tel.subscribe_position(), 5.0)
        ).relative_altitude_m > climbed.relative_altitude_m

        # stop streaming (destroy the Offboard plugin; telemetry keeps running)
        offboard._plugin.destroy()
        t_stop = time.monotonic()
        mode = await _until(
            lambda: _latest(tel.subscribe_flight_mode(), 3.0),
            lambda m: m != FlightMode.OFFBOARD,
            8.0,
            "leaving OFFBOARD",
        )
        waited = time.monotonic() - t_stop
        assert mode == FlightMode.RETURN_TO_LAUNCH  # no RC: NAV_RCL_ACT = Return, as recorded
        assert waited >= 0.9  # COM_OF_LOSS_T = 1 s, not earlier
    finally:
        if mavsdk is not None:
            with contextlib.suppress(Exception):  # the mock below must be stopped whatever happens
                mavsdk.destroy()
        rc: int | None
        if proc.poll() is None:
            proc.send_signal(signal.SIGINT)
            try:
                rc = proc.wait(10)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait(5)
                rc = None
        else:
            rc = proc.returncode
        print(log_path.read_text()[-3000:])
    assert rc == 0, f"mock exited with {rc}"
