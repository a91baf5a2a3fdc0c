"""Contact between the lander and the carrier: touchdown or crash (pure geometry, z-up ENU, SI).

Geometry (simple and stated): the carrier is a flat disc of radius ``carrier_radius_m`` (default
pad radius + lander arm length) and thickness ``carrier_thickness_m`` whose top face is the pad
plane; the pad is the central disc of radius ``pad_radius_m``. The lander is a cylinder of radius
``params.arm_length_m`` from its feet (``leg_height_m`` below the body origin) up to
``body_height_m`` above them. When the two volumes overlap:

* feet deeper than ``depth_tolerance_m`` below the pad plane, or moving up relative to the carrier:
  the lander came from below or through the side -> crash;
* body origin outside the pad radius -> crash (hit the carrier's edge / arms);
* relative speed above ``max_touchdown_speed_mps`` -> crash (too fast);
* tilt above ``max_tilt_deg`` -> crash (too tilted);
* otherwise -> touchdown.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import numpy as np

from planning.model import QuadrotorParams, tilt_rad


@dataclass(frozen=True)
class ContactResult:
    """Outcome of one contact check; speeds m/s, distances m."""

    kind: Literal["none", "touchdown", "crash"]
    reason: str
    relative_speed_mps: float
    horizontal_error_m: float


def check_contact(
    lander_state: np.ndarray,
    pad_position_enu_m: np.ndarray,
    pad_velocity_enu_mps: np.ndarray,
    params: QuadrotorParams,
    *,
    pad_radius_m: float = 0.25,
    max_touchdown_speed_mps: float = 0.5,
    max_tilt_deg: float = 20.0,
    leg_height_m: float = 0.0,
    carrier_radius_m: float | None = None,
    carrier_thickness_m: float = 0.15,
    body_height_m: float = 0.1,
    depth_tolerance_m: float = 0.05,
) -> ContactResult:
    """Touchdown when the feet reach the pad plane from above within the pad radius, with relative
    speed and tilt within limits; a hit from below / the side / too fast / too tilted is a crash.

    ``lander_state`` (13,) as :mod:`planning.model`; pad position/velocity (3,) ENU.
    Non-finite input is reported as a crash ("invalid state"), never as a touchdown.
    """
    x = np.asarray(lander_state, dtype=float)
    pad = np.asarray(pad_position_enu_m, dtype=float)
    pad_v = np.asarray(pad_velocity_enu_mps, dtype=float)
    if x.shape != (13,) or pad.shape != (3,) or pad_v.shape != (3,):
        raise ValueError("check_contact: lander_state (13,), pad position (3,), velocity (3,)")
    if not (np.all(np.isfinite(x)) and np.all(np.isfinite(pad)) and np.all(np.isfinite(pad_v))):
        return ContactResult("crash", "invalid state", math.inf, math.inf)
    rel_p = x[0:3] - pad
    rel_v = x[3:6] - pad_v
    speed = float(np.linalg.norm(rel_v))
    horiz = float(math.hypot(rel_p[0], rel_p[1]))
    r_carrier = pad_radius_m + params.arm_length_m if carrier_radius_m is None else carrier_radius_m
    feet_z = rel_p[2] - leg_height_m  # relative to the pad plane
    overlap = (
        horiz < r_carrier + params.arm_length_m
        and feet_z <= 0.0
        and feet_z + body_height_m >= -carrier_thickness_m
    )
    if not overlap:
        return ContactResult("none", "", speed, horiz)
    if feet_z < -depth_tolerance_m or rel_v[2] > 0.0:
        return ContactResult("crash", "hit the carrier from below or the side", speed, horiz)
    if horiz > pad_radius_m:
        return ContactResult(
            "crash", f"hit the carrier off the pad ({horiz:.2f} m from its centre)", speed, horiz
        )
    if speed > max_touchdown_speed_mps:
        # the part across the pad said too: it tells a slide from a sink (STATUSTEXT: 50 chars)
        across = float(math.hypot(rel_v[0], rel_v[1]))
        reason = f"touchdown too fast ({speed:.2f} m/s, {across:.2f} across)"
        return ContactResult("crash", reason, speed, horiz)
    tilt = math.degrees(tilt_rad(x[6:10]))
    if tilt > max_tilt_deg:
        return ContactResult("crash", f"touchdown too tilted ({tilt:.1f} deg)", speed, horiz)
    return ContactResult("touchdown", "on the pad", speed, horiz)
