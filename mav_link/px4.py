"""PX4 specifics: custom flight modes, and (below) arm / set-mode commands with COMMAND_ACK waits.

PX4 packs its mode into HEARTBEAT.custom_mode as ``main << 16 | sub << 24`` (px4_custom_mode.h);
MAV_CMD_DO_SET_MODE (176) takes param1 = 1 (MAV_MODE_FLAG_CUSTOM_MODE_ENABLED), param2 = main,
param3 = sub.
"""

from __future__ import annotations

from enum import IntEnum
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from mav_link.states import CommandAck
    from mav_link.transport import Link


class Px4MainMode(IntEnum):
    """PX4_CUSTOM_MAIN_MODE_* (px4_custom_mode.h)."""

    MANUAL = 1
    ALTCTL = 2
    POSCTL = 3
    AUTO = 4
    ACRO = 5
    OFFBOARD = 6
    STABILIZED = 7
    RATTITUDE = 8


class Px4AutoSubMode(IntEnum):
    """PX4_CUSTOM_SUB_MODE_AUTO_* (only meaningful when main == AUTO)."""

    READY = 1
    TAKEOFF = 2
    LOITER = 3
    MISSION = 4
    RTL = 5
    LAND = 6
    FOLLOW_TARGET = 8
    PRECLAND = 9


def encode_custom_mode(main: int, sub: int = 0) -> int:
    """HEARTBEAT.custom_mode for a PX4 (main, sub) mode pair."""
    if not (0 <= main <= 0xFF and 0 <= sub <= 0xFF):
        raise ValueError(f"PX4 mode out of range: main={main} sub={sub}")
    return (int(main) << 16) | (int(sub) << 24)


def decode_custom_mode(custom_mode: int) -> tuple[int, int]:
    """(main, sub) from HEARTBEAT.custom_mode (uint32)."""
    cm = int(custom_mode) & 0xFFFFFFFF
    return (cm >> 16) & 0xFF, (cm >> 24) & 0xFF


def mode_name(main: int, sub: int = 0) -> str:
    """Human name like QGroundControl shows: "OFFBOARD", "AUTO.LOITER", "AUTO.LAND"; unknown ->
    "MODE(main,sub)"."""
    try:
        main_name = Px4MainMode(main).name
    except ValueError:
        return f"MODE({main},{sub})"
    if main == Px4MainMode.AUTO:
        try:
            return f"AUTO.{Px4AutoSubMode(sub).name}"
        except ValueError:
            return f"AUTO({sub})"
    return main_name


OFFBOARD_MODE: tuple[int, int] = (Px4MainMode.OFFBOARD, 0)
HOLD_MODE: tuple[int, int] = (Px4MainMode.AUTO, Px4AutoSubMode.LOITER)
LAND_MODE: tuple[int, int] = (Px4MainMode.AUTO, Px4AutoSubMode.LAND)
RTL_MODE: tuple[int, int] = (Px4MainMode.AUTO, Px4AutoSubMode.RTL)


# ---------------------------------------------------------------------------------------------
# Commands: COMMAND_LONG with COMMAND_ACK wait, timeout and bounded retries.

MAV_CMD_COMPONENT_ARM_DISARM = 400
MAV_CMD_DO_SET_MODE = 176
MAV_CMD_REQUEST_MESSAGE = 512
MSG_ID_GPS_GLOBAL_ORIGIN = 49
MSG_ID_HOME_POSITION = 242
MAV_MODE_FLAG_CUSTOM_MODE_ENABLED = 1
MAV_RESULT_ACCEPTED = 0
MAV_RESULT_IN_PROGRESS = 5
ARM_FORCE_MAGIC = 21196.0


class CommandError(Exception):
    """A command did not succeed."""

    def __init__(self, command: int, message: str):
        super().__init__(message)
        self.command = command


class CommandRejected(CommandError):
    """PX4 answered with a MAV_RESULT other than ACCEPTED; ``result`` carries the code."""

    def __init__(self, command: int, result: int, result_name: str):
        super().__init__(command, f"command {command} rejected: {result_name} ({result})")
        self.result = result
        self.result_name = result_name


class CommandTimeout(CommandError):
    """No COMMAND_ACK after all attempts."""

    def __init__(self, command: int, attempts: int, timeout_s: float):
        super().__init__(
            command, f"command {command}: no COMMAND_ACK after {attempts} attempts x {timeout_s} s"
        )
        self.attempts = attempts


async def command_long(
    link: Link,
    command: int,
    params: tuple[float, ...] = (),
    *,
    target_system: int | None = None,
    target_component: int = 1,
    timeout_s: float = 1.0,
    retries: int = 3,
    in_progress_timeout_s: float = 5.0,
) -> CommandAck:
    """Send COMMAND_LONG to PX4 (system = the link's vehicle, component 1 by default) and wait for
    its COMMAND_ACK (any matching ACK after the first send counts, so a late answer to an earlier
    attempt is accepted). Re-sends (confirmation 1, 2, ...) after each ``timeout_s``, ``retries`` re-sends
    at most; MAV_RESULT_IN_PROGRESS extends the wait. Returns the accepting CommandAck; raises
    CommandRejected (with the MAV_RESULT) or CommandTimeout."""
    from mav_link.states import CommandAck as _Ack

    if retries < 0 or not timeout_s > 0:
        raise ValueError("retries must be >= 0 and timeout_s > 0")
    sysid = target_system
    if sysid is None:
        sysid = link.decoder.vehicle_system_id or link.decoder.config.vehicle_system_id or 1

    me = (link.encoder.system_id, link.encoder.component_id)

    def is_ack(ev: Any) -> bool:  # PX4's answer to us, not to another requester on the link
        return isinstance(ev, _Ack) and ev.command == command and ev.system_id == sysid and ev.is_for(*me)

    with link.subscribe(is_ack, maxsize=16) as acks:  # every matching ACK from the first send on

        async def next_ack(timeout: float) -> _Ack | None:
            ev = await acks.get(timeout)
            return ev if isinstance(ev, _Ack) else None

        for attempt in range(retries + 1):
            await link.send(
                link.encoder.command_long(command, params, sysid, target_component, confirmation=attempt)
            )
            ack = await next_ack(timeout_s)
            while ack is not None and ack.result == MAV_RESULT_IN_PROGRESS:
                ack = await next_ack(in_progress_timeout_s)
            if ack is None:
                continue
            if ack.result != MAV_RESULT_ACCEPTED:
                raise CommandRejected(command, ack.result, ack.result_name)
            return ack
    raise CommandTimeout(command, retries + 1, timeout_s)


async def arm(link: Link, force: bool = False, **kw: Any) -> CommandAck:
    """MAV_CMD_COMPONENT_ARM_DISARM param1 = 1 (param2 = 21196 forces it)."""
    return await command_long(
        link, MAV_CMD_COMPONENT_ARM_DISARM, (1.0, ARM_FORCE_MAGIC if force else 0.0), **kw
    )


async def disarm(link: Link, force: bool = False, **kw: Any) -> CommandAck:
    return await command_long(
        link, MAV_CMD_COMPONENT_ARM_DISARM, (0.0, ARM_FORCE_MAGIC if force else 0.0), **kw
    )


async def set_mode(link: Link, main: int, sub: int = 0, **kw: Any) -> CommandAck:
    """MAV_CMD_DO_SET_MODE: param1 = 1 (custom mode), param2 = main, param3 = sub. PX4 answers
    with two identical ACKs; the second is harmless (waiters only match ACKs after their send)."""
    return await command_long(
        link, MAV_CMD_DO_SET_MODE, (float(MAV_MODE_FLAG_CUSTOM_MODE_ENABLED), float(main), float(sub)), **kw
    )


async def set_offboard(link: Link, **kw: Any) -> CommandAck:
    return await set_mode(link, *OFFBOARD_MODE, **kw)


async def set_hold(link: Link, **kw: Any) -> CommandAck:
    return await set_mode(link, *HOLD_MODE, **kw)


async def set_land(link: Link, **kw: Any) -> CommandAck:
    return await set_mode(link, *LAND_MODE, **kw)


async def request_message(link: Link, message_id: int, **kw: Any) -> CommandAck:
    """MAV_CMD_REQUEST_MESSAGE: have the autopilot send ``message_id`` once (e.g. GPS_GLOBAL_ORIGIN,
    which PX4 sends only once at start: a companion that joins later must ask for it, for the
    vehicle and, with ``target_system``, for the carrier)."""
    return await command_long(link, MAV_CMD_REQUEST_MESSAGE, (float(message_id),), **kw)
