"""The hold envelope: every setpoint that leaves is safe to be the last one PX4 holds.

Checked against an independent time-stepped integration of the same vertical motion (hold, then
braking), and on cases worked by hand."""

from __future__ import annotations

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from companion.safety import HoldEnvelope, hold_impact_speed_mps, hold_safe_thrust_n

ENV = HoldEnvelope(hold_s=1.2, brake_mps2=2.0, impact_mps=1.0)
G = 9.81
M = 1.0


def _integrated_impact(h: float, v: float, a: float, env: HoldEnvelope, dt: float = 1e-5) -> float:
    """Semi-analytic stepping: accel ``a`` for ``hold_s``, then +brake while descending."""
    t = 0.0
    while True:
        acc = a if t < env.hold_s else (env.brake_mps2 if v < 0 else 0.0)
        if t >= env.hold_s and v >= 0:
            return 0.0
        h_next = h + v * dt + 0.5 * acc * dt * dt
        v_next = v + acc * dt
        if h_next <= 0.0:
            return max(-v_next, 0.0)
        h, v, t = h_next, v_next, t + dt
        if t > 30.0:
            return 0.0


def test_hand_worked_cases() -> None:
    # hovering 1.5 m up at 1.5 m/s down, thrust at hover: meets the pad after 1 s at 1.5 m/s
    assert hold_impact_speed_mps(1.5, -1.5, 0.0, ENV) == pytest.approx(1.5)
    # the same at 3 m: 1.2 s held -> 1.2 m up, still 1.5 m/s down; braked at 2 -> sqrt(2.25 - 4.8) < 0
    assert hold_impact_speed_mps(3.0, -1.5, 0.0, ENV) == 0.0
    # climbing: never
    assert hold_impact_speed_mps(0.5, 0.5, -1.0, ENV) == 0.0
    # a slow terminal descent (0.3 m/s at 0.3 m, hover thrust) meets the pad at 0.3 m/s: allowed
    assert hold_impact_speed_mps(0.3, -0.3, 0.0, ENV) == pytest.approx(0.3)
    # already on (or below) the surface: the descent speed itself
    assert hold_impact_speed_mps(0.0, -0.4, 0.0, ENV) == 0.4
    # a braking descent that stops above the pad inside the hold, then climbs: never
    assert hold_impact_speed_mps(1.0, -1.0, 2.0, ENV) == 0.0  # lowest point 0.75 m at t = 0.5 s


@settings(max_examples=300, deadline=None)
@given(
    h=st.floats(0.05, 6.0),
    v=st.floats(-4.0, 2.0),
    a=st.floats(-8.0, 6.0),
)
def test_impact_speed_matches_an_independent_integration(h: float, v: float, a: float) -> None:
    """Within 2 mm/s, compared as speed squared (energy): at a grazing contact the speed is the
    square root of a near-zero margin, and the stepping's own position error (a step of 1e-5 s
    at up to 4 m/s: 4e-5 m, 1.6e-4 m^2/s^2 of v^2 at the 2 m/s^2 brake) moves it by more than
    2 mm/s there (found: h 3.143 m, v -1.882 m/s, a 0: 0.0041 against 0.0096 m/s)."""
    exact = hold_impact_speed_mps(h, v, a, ENV)
    stepped = _integrated_impact(h, v, a, ENV)
    assert abs(exact**2 - stepped**2) <= 2e-3 * (exact + stepped) + 2e-4, (exact, stepped)


@settings(max_examples=200, deadline=None)
@given(
    h=st.floats(0.05, 6.0),
    v=st.floats(-4.0, 1.0),
    thrust=st.floats(0.5, 20.0),
    tilt_deg=st.floats(0.0, 35.0),
)
def test_floor_is_the_least_safe_thrust_and_never_lowers_the_command(
    h: float, v: float, thrust: float, tilt_deg: float
) -> None:
    c = math.cos(math.radians(tilt_deg))
    f_max = 20.0

    def impact(f: float) -> float:
        return hold_impact_speed_mps(h, v, f * c / M - G, ENV)

    f = hold_safe_thrust_n(h, v, thrust, c, M, G, f_max, ENV)
    assert thrust <= f <= max(thrust, f_max)
    if impact(thrust) <= ENV.impact_mps:
        assert f == thrust  # a safe command is left alone
    elif impact(f_max) <= ENV.impact_mps:
        assert impact(f) <= ENV.impact_mps + 1e-6  # safe when held ...
        assert impact(f - 1e-3 * f_max) > ENV.impact_mps - 1e-6  # ... and no more than needed
    else:
        assert f == f_max  # the most the envelope can do


def test_floor_on_the_genuine_px4_kill_case() -> None:
    """SIH quadx (1 kg, 20 N): 1.5 m above the ground at 1.5 m/s down with a low-thrust dive (0.8 of
    hover) -- the setpoint that, held 1.1 s by PX4, met the ground at about 3 m/s. The floor raises it
    above hover; the attitude is untouched."""
    hover = M * G
    f = hold_safe_thrust_n(1.5, -1.5, 0.8 * hover, 1.0, M, G, 20.0, ENV)
    assert hold_impact_speed_mps(1.5, -1.5, 0.8 * hover / M - G, ENV) > 2.0
    assert f > hover and hold_impact_speed_mps(1.5, -1.5, f / M - G, ENV) == pytest.approx(1.0, abs=1e-6)


def test_envelope_off_or_bad_inputs_leave_the_thrust_alone() -> None:
    off = HoldEnvelope(hold_s=0.0)
    assert hold_safe_thrust_n(1.0, -3.0, 2.0, 1.0, M, G, 20.0, off) == 2.0
    assert hold_safe_thrust_n(math.nan, -3.0, 2.0, 1.0, M, G, 20.0, ENV) == 2.0
    assert hold_safe_thrust_n(1.0, -3.0, 2.0, -0.2, M, G, 20.0, ENV) == 2.0  # upside down: not ours
