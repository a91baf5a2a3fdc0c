"""PX4's multicopter land detector, modelled from MulticopterLandDetector (PX4 main 02e73e3b).

Pure numerics. Three stages, each a hysteresis that turns true only after its condition has held
for a third of the detection time (1 s without a range sensor) and false at once:

* **ground contact**: low thrust (at most ``MPC_THR_MIN + (hover - MPC_THR_MIN) * k``, ``k`` 0.6
  with a valid hover-thrust estimate, 0.3 without), no vertical movement (estimated ``|vz|`` under
  ``LNDMC_Z_VEL_MAX``, 2.5x once landed), no horizontal movement (under ``LNDMC_XY_VEL_MAX``)
  and, under climb-rate control (AUTO modes), a commanded descent;
* **maybe landed**: minimum thrust (under climb-rate control 10 % of the way from MPC_THR_MIN to
  hover; otherwise, e.g. OFFBOARD attitude, ``MPC_MANTHR_MIN + 0.01`` = 0.09), not in free fall
  (specific force under 2 m/s^2 for 0.3 s), roll/pitch rate at most ``LNDMC_ROT_MAX`` (2.5x once
  landed), and ground contact;
* **landed**: maybe landed held.

Disarmed counts as landed. Under OFFBOARD attitude control a service that still commands tilt
after contact keeps the airframe rocking (rates over 20 deg/s) or its thrust above 0.09: no
ON_GROUND, as measured on PX4 (26-100 s without).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from mav_link.mock.profile import Px4LandDetector


class Hysteresis:
    """PX4-style hysteresis: the state turns true after the request has been true for
    ``true_after_s``; it turns false at once."""

    def __init__(self, initial: bool, true_after_s: float) -> None:
        self.state = initial
        self.true_after_s = true_after_s
        self._requested = initial
        self._since: float = -math.inf

    def update(self, requested: bool, t_s: float) -> bool:
        if requested != self._requested:
            self._requested = requested
            self._since = t_s
        if requested and not self.state and t_s - self._since >= self.true_after_s - 1e-9:
            self.state = True
        elif not requested:
            self.state = False
        return self.state


@dataclass(frozen=True)
class LandDetectorInput:
    """What PX4's land detector reads (units SI, world ENU, body FLU).

    ``thrust``: the collective thrust setpoint in [0, 1]; ``vel_est_enu_mps`` (3,) the EKF's
    velocity; ``rates_flu_radps`` (3,) filtered gyro; ``specific_force_mps2`` its norm (about g at
    rest); ``climb_rate_control``: a climb-rate controller is on (AUTO / position modes);
    ``descending``: that controller's vertical velocity setpoint points down faster than
    1.1 ``LNDMC_Z_VEL_MAX``; ``hover_thrust``: the hover-thrust estimate (or MPC_THR_HOVER) and
    ``hover_valid`` whether the estimator has a valid one.
    """

    armed: bool
    thrust: float
    vel_est_enu_mps: tuple[float, float, float]
    rates_flu_radps: tuple[float, float, float]
    specific_force_mps2: float
    climb_rate_control: bool
    descending: bool
    hover_thrust: float
    hover_valid: bool


class MulticopterLandDetector:
    """Ground contact -> maybe landed -> landed, as PX4 (see the module docstring)."""

    def __init__(self, params: Px4LandDetector, initial_landed: bool = True) -> None:
        self.params = params
        stage = params.detection_time_s / 3.0
        self._ground_contact = Hysteresis(initial_landed, stage)
        self._maybe_landed = Hysteresis(initial_landed, stage)
        self._landed = Hysteresis(initial_landed, stage)
        self._freefall = Hysteresis(False, 0.3)
        self.rotational_movement = False
        self.vertical_movement = False
        self.low_thrust = False

    @property
    def ground_contact(self) -> bool:
        return self._ground_contact.state

    @property
    def maybe_landed(self) -> bool:
        return self._maybe_landed.state

    @property
    def landed(self) -> bool:
        return self._landed.state

    @property
    def freefall(self) -> bool:
        return self._freefall.state

    def update(self, t_s: float, inp: LandDetectorInput) -> bool:
        """Run one detector cycle at sim time ``t_s``; returns ``landed``."""
        p = self.params
        landed_before = self._landed.state
        self._freefall.update(inp.specific_force_mps2 < 2.0, t_s)
        vz_max = p.z_vel_max_mps * (2.5 if landed_before else 1.0)
        vx, vy, vz = inp.vel_est_enu_mps
        self.vertical_movement = not abs(vz) < vz_max
        horizontal = math.hypot(vx, vy) > p.xy_vel_max_mps
        k = 0.6 if inp.hover_valid else 0.3
        low = p.thr_min + (inp.hover_thrust - p.thr_min) * k
        self.low_thrust = inp.thrust <= low
        contact = self.low_thrust
        if inp.climb_rate_control and not (self._maybe_landed.state or landed_before):
            contact = contact and inp.descending
        gc = (not inp.armed) or (contact and not horizontal and not self.vertical_movement)
        self._ground_contact.update(gc, t_s)
        if inp.climb_rate_control:
            min_thr = p.thr_min + (inp.hover_thrust - p.thr_min) * 0.1
        else:
            min_thr = p.manthr_min + 0.01
        rot_max = math.radians(p.rot_max_degps) * (2.5 if landed_before else 1.0)
        wx, wy, _ = inp.rates_flu_radps
        self.rotational_movement = math.hypot(wx, wy) > rot_max
        ml = (not inp.armed) or (
            inp.thrust <= min_thr
            and not self._freefall.state
            and not self.rotational_movement
            and self._ground_contact.state
        )
        self._maybe_landed.update(ml, t_s)
        return self._landed.update((not inp.armed) or self._maybe_landed.state, t_s)
