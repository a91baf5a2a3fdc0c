"""Carrier (AVC) motion models: where the pad is, ``p_a(t)``, ``v_a(t)``, ``a_a(t)`` (z-up, SI).

All models are pure functions of time (s, plan clock). They describe the carrier reference point;
the pad (touchdown point) is that point plus ``pad_offset_m`` (constant, inertial frame).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from planning.model import FloatArray


class CarrierMotion(Protocol):
    """Anything that predicts the carrier's motion on the plan clock."""

    def position_m(self, t_s: float) -> FloatArray: ...
    def velocity_mps(self, t_s: float) -> FloatArray: ...
    def acceleration_mps2(self, t_s: float) -> FloatArray: ...


@dataclass(frozen=True)
class StaticCarrier:
    """Carrier hovering at a fixed point."""

    position0_m: tuple[float, float, float]

    def position_m(self, t_s: float) -> FloatArray:
        return np.array(self.position0_m, dtype=float)

    def velocity_mps(self, t_s: float) -> FloatArray:
        return np.zeros(3)

    def acceleration_mps2(self, t_s: float) -> FloatArray:
        return np.zeros(3)


@dataclass(frozen=True)
class ConstantVelocityCarrier:
    """Carrier moving in a straight line: ``p(t) = p0 + v t``."""

    position0_m: tuple[float, float, float]
    velocity0_mps: tuple[float, float, float]

    def position_m(self, t_s: float) -> FloatArray:
        return np.array(self.position0_m, dtype=float) + t_s * np.array(self.velocity0_mps, dtype=float)

    def velocity_mps(self, t_s: float) -> FloatArray:
        return np.array(self.velocity0_mps, dtype=float)

    def acceleration_mps2(self, t_s: float) -> FloatArray:
        return np.zeros(3)


@dataclass(frozen=True)
class CircleCarrier:
    """Carrier flying a horizontal circle at constant speed.

    ``angle(t) = phase0_rad + direction * speed / radius * t`` measured from +x about +z;
    direction +1 is counter-clockwise seen from above (+z).
    """

    center_m: tuple[float, float, float]
    radius_m: float
    speed_mps: float
    phase0_rad: float
    direction: int = 1
    _omega: float = field(init=False, repr=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "_omega", self.direction * self.speed_mps / self.radius_m)

    def _angle(self, t_s: float) -> float:
        return self.phase0_rad + self._omega * t_s

    def position_m(self, t_s: float) -> FloatArray:
        a = self._angle(t_s)
        c = np.array(self.center_m, dtype=float)
        return c + self.radius_m * np.array([math.cos(a), math.sin(a), 0.0])

    def velocity_mps(self, t_s: float) -> FloatArray:
        a = self._angle(t_s)
        return self.radius_m * self._omega * np.array([-math.sin(a), math.cos(a), 0.0])

    def acceleration_mps2(self, t_s: float) -> FloatArray:
        a = self._angle(t_s)
        return -self.radius_m * self._omega**2 * np.array([math.cos(a), math.sin(a), 0.0])


@dataclass(frozen=True)
class ShiftedCarrier:
    """Another motion seen on a clock shifted by ``t_offset_s`` (used when replanning mid-flight)."""

    base: CarrierMotion
    t_offset_s: float

    def position_m(self, t_s: float) -> FloatArray:
        return self.base.position_m(t_s + self.t_offset_s)

    def velocity_mps(self, t_s: float) -> FloatArray:
        return self.base.velocity_mps(t_s + self.t_offset_s)

    def acceleration_mps2(self, t_s: float) -> FloatArray:
        return self.base.acceleration_mps2(t_s + self.t_offset_s)
