"""The service's own touchdown detector: contact with the pad from pad-relative height, vertical
speed and commanded thrust, with PX4's landed state as one more witness, not the only one.

Why: under OFFBOARD attitude control PX4's land detector may never say ON_GROUND (measured on PX4
SIH: none in 26-35 s after contact; it needs roll/pitch rates <= LNDMC_ROT_MAX and thrust <=
MPC_MANTHR_MIN + 0.01, which a tracker still commanding tilt and hover thrust never gives). So the
service decides contact itself, then commands a level, low-thrust settle (which also lets PX4's
detector confirm), then disarms; and the whole descent-to-disarm has a time bound.

Pure logic, time passed in (seconds on any monotonic clock), no I/O.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import Enum


class ContactPhase(Enum):
    AIRBORNE = "airborne"
    CONTACT = "contact"  # looks supported by the pad; waiting for it to hold
    CONFIRMED = "confirmed"  # held for confirm_s (or PX4 says ON_GROUND): safe to settle and disarm


@dataclass(frozen=True)
class TouchdownConfig:
    """``contact_height_m``: feet this close above the pad (plus ``sigma_factor`` times the pad
    height's 1-sigma uncertainty) may be touching; ``still_speed_mps``: vertical speed relative to
    the pad below this counts as resting; ``max_thrust_ratio``: commanded thrust below this fraction
    of hover thrust means the pad carries part of the weight; ``confirm_s``: contact must hold this
    long; ``settle_thrust_norm``: normalized thrust during the settle (below PX4's MPC_MANTHR_MIN +
    0.01 = 0.09 so its land detector can confirm too); ``max_descent_s``: from the start of the
    terminal descent (or of the descent from the alignment gate) to a confirmed contact at most
    this long, else the landing has failed (never while resting on the pad, confirming)."""

    contact_height_m: float = 0.08
    sigma_factor: float = 2.0
    still_speed_mps: float = 0.12
    max_thrust_ratio: float = 0.85
    confirm_s: float = 0.3
    settle_thrust_norm: float = 0.085
    max_descent_s: float = 8.0

    def __post_init__(self) -> None:
        for name in ("contact_height_m", "still_speed_mps", "confirm_s", "max_descent_s"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"touchdown.{name} = {v}: must be > 0")
        if not (0.0 < self.max_thrust_ratio < 1.0):
            raise ValueError(f"touchdown.max_thrust_ratio = {self.max_thrust_ratio}: must be in (0, 1)")
        if not (0.0 <= self.settle_thrust_norm < 0.2):
            raise ValueError(f"touchdown.settle_thrust_norm = {self.settle_thrust_norm}: must be in [0, 0.2)")


@dataclass(frozen=True)
class ContactStatus:
    phase: ContactPhase
    timed_out: bool  # the descent has lasted longer than max_descent_s without a confirmed contact
    reason: str  # why it is (not) in contact, for events and the report


class TouchdownDetector:
    """Call :meth:`start` when the terminal descent begins, then :meth:`update` every tick."""

    def __init__(self, config: TouchdownConfig | None = None) -> None:
        self.config = config or TouchdownConfig()
        self._descent_since: float | None = None
        self._contact_since: float | None = None
        self._confirmed = False

    def start(self, t_s: float) -> None:
        self._descent_since = t_s
        self._contact_since = None
        self._confirmed = False

    def reset(self) -> None:
        self._descent_since = self._contact_since = None
        self._confirmed = False

    @property
    def confirmed(self) -> bool:
        return self._confirmed

    def update(
        self,
        t_s: float,
        height_above_pad_m: float,
        vz_rel_mps: float,
        thrust_ratio: float,
        pad_height_std_m: float,
        px4_on_ground: bool,
    ) -> ContactStatus:
        """``height_above_pad_m``: feet above the pad (estimated); ``vz_rel_mps``: vertical speed
        relative to the pad (z up); ``thrust_ratio``: commanded collective thrust / hover thrust;
        ``pad_height_std_m``: 1-sigma of the pad height relative to the vehicle."""
        c = self.config
        timed_out = (
            self._descent_since is not None
            and not self._confirmed
            and t_s - self._descent_since > c.max_descent_s
        )
        if self._confirmed:
            return ContactStatus(ContactPhase.CONFIRMED, False, "contact confirmed")
        if px4_on_ground:
            self._confirmed = True
            return ContactStatus(ContactPhase.CONFIRMED, False, "PX4 landed state ON_GROUND")
        vals = (height_above_pad_m, vz_rel_mps, thrust_ratio, pad_height_std_m)
        if not all(math.isfinite(v) for v in vals):
            self._contact_since = None
            return ContactStatus(ContactPhase.AIRBORNE, timed_out, "relative state not finite")
        reach = c.contact_height_m + c.sigma_factor * max(pad_height_std_m, 0.0)
        why = ""
        if height_above_pad_m > reach:
            why = f"{height_above_pad_m:.2f} m above the pad (contact within {reach:.2f} m)"
        elif abs(vz_rel_mps) > c.still_speed_mps:
            why = f"moving {vz_rel_mps:+.2f} m/s relative to the pad"
        elif thrust_ratio > c.max_thrust_ratio:
            why = f"thrust {thrust_ratio:.2f} x hover: still carrying its weight"
        if why:
            self._contact_since = None
            return ContactStatus(ContactPhase.AIRBORNE, timed_out, why)
        if self._contact_since is None:
            self._contact_since = t_s
        if t_s - self._contact_since >= c.confirm_s:
            self._confirmed = True
            return ContactStatus(ContactPhase.CONFIRMED, False, f"resting on the pad for {c.confirm_s:.1f} s")
        # resting on the pad: never timed out (a go-around from here lifts off tilting on the pad:
        # campaign, two crashes "touchdown too tilted" 1 s after a go-around ordered on contact)
        return ContactStatus(ContactPhase.CONTACT, False, "resting on the pad, confirming")


@dataclass(frozen=True)
class SupportConfig:
    """When the service may force a disarm that PX4 refused ("Disarming denied: not landed").

    ``max_thrust_ratio``: the settle's thrust must be at most this fraction of hover thrust (the
    settle commands 0.085 against hover ~0.5: a ratio of ~0.17); ``still_speed_mps`` and
    ``max_height_change_m``: vertical speed relative to the pad and the spread of the pad-relative
    height over the window; ``hold_s``: the window. Why this proves support: at a thrust ratio r
    an unsupported vehicle falls at (1 - r) g, i.e. at r = 0.3 it would sink 3.4 m in 1 s; held
    within a few cm of the pad for that long, something carries it, and the pad is under it."""

    max_thrust_ratio: float = 0.3
    still_speed_mps: float = 0.1
    max_height_change_m: float = 0.04
    hold_s: float = 1.0


class SupportWitness:
    """Physical evidence that the pad carries the vehicle: pad-relative height unchanged at a
    thrust far below hover for ``hold_s``. Pure logic, time passed in."""

    def __init__(self, config: SupportConfig | None = None) -> None:
        self.config = config or SupportConfig()
        self.reset()

    def reset(self) -> None:
        self._since: float | None = None
        self._z_lo = math.inf
        self._z_hi = -math.inf
        self.reason = "not observed"

    def update(self, t_s: float, height_above_pad_m: float, vz_rel_mps: float, thrust_ratio: float) -> bool:
        """True once held for ``hold_s`` (``reason`` says why not, otherwise)."""
        c = self.config
        vals = (height_above_pad_m, vz_rel_mps, thrust_ratio)
        why = ""
        if not all(math.isfinite(v) for v in vals):
            why = "relative state not finite"
        elif thrust_ratio > c.max_thrust_ratio:
            why = f"thrust {thrust_ratio:.2f} x hover (support shown at <= {c.max_thrust_ratio:.2f})"
        elif abs(vz_rel_mps) > c.still_speed_mps:
            why = f"moving {vz_rel_mps:+.2f} m/s relative to the pad"
        if why:
            self.reset()
            self.reason = why
            return False
        if self._since is None:
            self._since = t_s
        self._z_lo = min(self._z_lo, height_above_pad_m)
        self._z_hi = max(self._z_hi, height_above_pad_m)
        if self._z_hi - self._z_lo > c.max_height_change_m:
            spread = self._z_hi - self._z_lo
            self.reset()
            self.reason = f"pad-relative height changed {spread:.2f} m at low thrust"
            return False
        held = t_s - self._since
        if held >= c.hold_s:
            self.reason = f"held on the pad at {thrust_ratio:.2f} x hover thrust for {held:.1f} s"
            return True
        self.reason = "holding, confirming"
        return False
