"""How well the service knows where the pad is relative to the vehicle, and whether that is good
enough to descend onto it.

Why: the paper flew with motion capture, one precise frame for both vehicles. On PX4 with GPS each
vehicle's EKF has its own origin and its own errors: measured on PX4 SIH, the carrier's pad height
relative to the lander read -0.28 .. +0.49 m at rest (truth 0) and up to 1 m off in flight,
horizontal p95 0.3-0.4 m, while each EKF reported a vertical 1-sigma of about 0.08 m: the bias
between two independent estimates is not in either one's covariance. With external vision in one
frame the two agree to 2-3 cm p50. A terminal descent planned onto a pad whose height is known to
tenths of a metre either stops in the air or hits the pad at speed, so the service must know which
case it is in and refuse to descend blind.

Pure numerics: 1-sigma values in metres, horizontal (radial, per axis) and vertical.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from mav_link.states import FrameSource


@dataclass(frozen=True)
class RelativeStateConfig:
    """``independent_bias_m``: (horizontal, vertical) 1-sigma of the bias between two independent
    EKFs' frames, added when the carrier comes through its global position (defaults from PX4 SIH
    with GPS, see the module docstring); ``unknown_std_m``: assumed when an EKF reports no
    covariance; ``max_horizontal_std_m`` / ``max_vertical_std_m``: the terminal descent is refused
    above these (2 sigma within the touchdown offset bound and within the height a contact
    detector tolerates)."""

    independent_bias_m: tuple[float, float] = (0.2, 0.3)
    unknown_std_m: float = 0.5
    max_horizontal_std_m: float = 0.10
    max_vertical_std_m: float = 0.05

    def __post_init__(self) -> None:
        vals = {
            "independent_bias_m[0]": self.independent_bias_m[0],
            "independent_bias_m[1]": self.independent_bias_m[1],
            "unknown_std_m": self.unknown_std_m,
            "max_horizontal_std_m": self.max_horizontal_std_m,
            "max_vertical_std_m": self.max_vertical_std_m,
        }
        for name, v in vals.items():
            if not (math.isfinite(v) and v >= 0.0):
                raise ValueError(f"relative_state.{name} = {v}: must be >= 0")


@dataclass(frozen=True)
class PadUncertainty:
    """1-sigma of the pad's position relative to the vehicle (m) and what it rests on."""

    horizontal_m: float
    vertical_m: float
    shared_frame: bool  # both estimates in one frame (shared origin), no inter-frame bias
    basis: str  # e.g. "shared frame, EKF covariances" / "independent frames (global position)"

    def descent_refusal(self, config: RelativeStateConfig) -> str:
        """Why a terminal descent must not be flown on this estimate ("" when it may)."""
        if self.vertical_m > config.max_vertical_std_m:
            lim = config.max_vertical_std_m
            return f"pad height known to +-{self.vertical_m:.2f} m (1 sigma, limit {lim:.2f}): {self.basis}"
        if self.horizontal_m > config.max_horizontal_std_m:
            return (
                f"pad position known to +-{self.horizontal_m:.2f} m (1 sigma, limit "
                f"{config.max_horizontal_std_m:.2f}): {self.basis}"
            )
        return ""


def _split(std_enu: npt.ArrayLike | None, unknown: float) -> tuple[float, float]:
    if std_enu is None:
        return unknown, unknown
    s = np.asarray(std_enu, dtype=float).reshape(-1)
    if s.shape != (3,) or not np.all(np.isfinite(s)):
        return unknown, unknown
    return float(max(s[0], s[1])), float(s[2])


def pad_uncertainty(
    vehicle_std_enu_m: npt.ArrayLike | None,
    carrier_std_enu_m: npt.ArrayLike | None,
    frame_source: FrameSource,
    config: RelativeStateConfig | None = None,
) -> PadUncertainty:
    """Combine both estimators' own 1-sigma (independent errors: root-sum-square) and, when the
    carrier's position crossed from its frame to the vehicle's through global positions, the bias
    between the two frames."""
    c = config or RelativeStateConfig()
    vh, vv = _split(vehicle_std_enu_m, c.unknown_std_m)
    ch, cv = _split(carrier_std_enu_m, c.unknown_std_m)
    shared = frame_source == FrameSource.LOCAL_NED
    bh, bv = (0.0, 0.0) if shared else c.independent_bias_m
    known = vehicle_std_enu_m is not None and carrier_std_enu_m is not None
    basis = ("shared frame" if shared else "independent frames (global position)") + (
        ", EKF covariances" if known else ", an EKF reports no covariance"
    )
    return PadUncertainty(
        horizontal_m=math.sqrt(vh * vh + ch * ch + bh * bh),
        vertical_m=math.sqrt(vv * vv + cv * cv + bv * bv),
        shared_frame=shared,
        basis=basis,
    )
