"""PX4's mode tables and command numbers: pure data and conversions (no I/O; the commands that
send them are in :mod:`mav_link.px4_commands`).

PX4 packs its mode into HEARTBEAT.custom_mode as ``main << 16 | sub << 24`` (px4_custom_mode.h);
MAV_CMD_DO_SET_MODE (176) takes param1 = 1 (MAV_MODE_FLAG_CUSTOM_MODE_ENABLED), param2 = main,
param3 = sub.
"""

from __future__ import annotations

from enum import IntEnum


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


# MAVLink command and message numbers PX4 is sent (common.xml)
MAV_CMD_COMPONENT_ARM_DISARM = 400
MAV_CMD_DO_SET_MODE = 176
MAV_CMD_REQUEST_MESSAGE = 512
MSG_ID_GPS_GLOBAL_ORIGIN = 49
MSG_ID_HOME_POSITION = 242
MAV_MODE_FLAG_CUSTOM_MODE_ENABLED = 1
MAV_RESULT_ACCEPTED = 0
MAV_RESULT_IN_PROGRESS = 5
ARM_FORCE_MAGIC = 21196.0
