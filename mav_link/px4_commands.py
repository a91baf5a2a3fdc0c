"""PX4 commands: arm / disarm / set-mode / request-message as COMMAND_LONG with a COMMAND_ACK wait,
timeout and bounded retries, typed errors carrying the MAV_RESULT (I/O over a :class:`Link`; the mode
tables and numbers they use are in :mod:`mav_link.px4_modes`).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING, Any

from mav_link.px4_modes import (
    ARM_FORCE_MAGIC,
    HOLD_MODE,
    LAND_MODE,
    MAV_CMD_COMPONENT_ARM_DISARM,
    MAV_CMD_DO_SET_MODE,
    MAV_CMD_REQUEST_MESSAGE,
    MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
    MAV_RESULT_ACCEPTED,
    MAV_RESULT_IN_PROGRESS,
    OFFBOARD_MODE,
)

if TYPE_CHECKING:
    from mav_link.states import CommandAck
    from mav_link.transport import Link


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


class CommandCancelled(CommandError):
    """Not re-sent: the caller no longer wanted it (``still_wanted`` said so) before an ACK."""

    def __init__(self, command: int, attempts: int):
        super().__init__(command, f"command {command}: no longer wanted after {attempts} attempt(s)")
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
    still_wanted: Callable[[], bool] | None = None,
) -> CommandAck:
    """Send COMMAND_LONG to PX4 (system = the link's vehicle, component 1 by default) and wait for
    its COMMAND_ACK (any matching ACK after the first send counts, so a late answer to an earlier
    attempt is accepted). Re-sends (confirmation 1, 2, ...) after each ``timeout_s``, ``retries`` re-sends
    at most; MAV_RESULT_IN_PROGRESS extends the wait. ``still_wanted`` (optional) is asked before
    each re-send: False ends it with CommandCancelled (a HOLD lost in a link gap must not reach
    PX4 after the mission took the vehicle back). Returns the accepting CommandAck; raises
    CommandRejected (with the MAV_RESULT), CommandTimeout or CommandCancelled."""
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
            if attempt > 0 and still_wanted is not None and not still_wanted():
                raise CommandCancelled(command, attempt)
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
