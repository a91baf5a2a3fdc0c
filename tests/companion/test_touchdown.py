"""The service's own touchdown detector (companion.touchdown)."""

from __future__ import annotations

import math

import pytest

from companion.touchdown import ContactPhase, TouchdownConfig, TouchdownDetector


def _run(samples: list[tuple[float, float, float, float, float, bool]]) -> list[ContactPhase]:
    det = TouchdownDetector()
    det.start(0.0)
    return [det.update(*s).phase for s in samples]


def test_resting_on_the_pad_with_low_thrust_is_confirmed_after_confirm_s_without_px4() -> None:
    # 0.02 m above, still, thrust 0.6 x hover (the pad carries the rest), PX4 silent (as under OFFBOARD)
    phases = _run([(0.02 * k, 0.02, 0.0, 0.6, 0.01, False) for k in range(0, 20)])
    # k*0.02 s: contact from t=0, confirmed once 0.3 s have passed (t = 0.30 at k = 15)
    assert phases[0] == ContactPhase.CONTACT
    assert phases[14] == ContactPhase.CONTACT
    assert phases[15] == ContactPhase.CONFIRMED and phases[-1] == ContactPhase.CONFIRMED


@pytest.mark.parametrize(
    ("height", "vz", "ratio", "why"),
    [
        (0.40, 0.0, 0.6, "above the pad"),  # hovering low over the pad
        (0.03, -0.30, 0.6, "moving"),  # still sinking: the pad is not under it (or it bounces)
        (0.03, 0.0, 1.0, "carrying its weight"),  # hovering with the feet just over the pad
    ],
)
def test_no_contact_when_any_condition_fails(height: float, vz: float, ratio: float, why: str) -> None:
    det = TouchdownDetector()
    det.start(0.0)
    for k in range(100):
        st = det.update(0.02 * k, height, vz, ratio, 0.01, False)
        assert st.phase == ContactPhase.AIRBORNE, st
    assert why in st.reason


def test_an_interrupted_contact_starts_its_confirmation_again() -> None:
    det = TouchdownDetector(TouchdownConfig(confirm_s=0.3))
    det.start(0.0)
    assert det.update(0.0, 0.02, 0.0, 0.5, 0.01, False).phase == ContactPhase.CONTACT
    assert det.update(0.2, 0.02, 0.5, 0.5, 0.01, False).phase == ContactPhase.AIRBORNE  # bounced
    assert det.update(0.3, 0.02, 0.0, 0.5, 0.01, False).phase == ContactPhase.CONTACT
    assert det.update(0.55, 0.02, 0.0, 0.5, 0.01, False).phase == ContactPhase.CONTACT  # 0.25 s only
    assert det.update(0.61, 0.02, 0.0, 0.5, 0.01, False).phase == ContactPhase.CONFIRMED


def test_px4_on_ground_confirms_at_once_and_an_uncertain_pad_widens_the_reach() -> None:
    det = TouchdownDetector()
    det.start(0.0)
    assert det.update(0.0, 1.0, 0.0, 1.0, 0.0, True).phase == ContactPhase.CONFIRMED
    det = TouchdownDetector()
    det.start(0.0)
    # 0.25 m "above" a pad whose height is known to 0.1 m (1 sigma): reach 0.08 + 2 * 0.1 = 0.28 m
    assert det.update(0.0, 0.25, 0.0, 0.5, 0.10, False).phase == ContactPhase.CONTACT
    assert det.update(0.0, 0.25, 0.0, 0.5, 0.05, False).phase == ContactPhase.AIRBORNE


def test_the_descent_has_a_time_bound_and_garbage_is_never_contact() -> None:
    det = TouchdownDetector(TouchdownConfig(max_descent_s=8.0))
    det.start(10.0)
    assert not det.update(17.9, 0.5, -0.1, 0.9, 0.01, False).timed_out
    st = det.update(18.1, 0.5, -0.1, 0.9, 0.01, False)
    assert st.timed_out and st.phase == ContactPhase.AIRBORNE
    for bad in (math.nan, math.inf):
        st = det.update(18.2, bad, 0.0, 0.5, 0.01, False)
        assert st.phase == ContactPhase.AIRBORNE and "not finite" in st.reason


def test_resting_on_the_pad_past_the_bound_is_not_a_timeout() -> None:
    """A go-around ordered while the feet rest on the pad lifts off tilting on it (campaign: two
    crashes 1 s later, 24 and 27 deg): contact that is still confirming is never timed out."""
    det = TouchdownDetector(TouchdownConfig(max_descent_s=8.0, confirm_s=0.3))
    det.start(10.0)
    st = det.update(18.05, 0.02, -0.02, 0.5, 0.01, False)
    assert st.phase == ContactPhase.CONTACT and not st.timed_out
    assert det.update(18.2, 0.02, 0.0, 0.5, 0.01, False).phase == ContactPhase.CONTACT
    assert det.update(18.4, 0.02, 0.0, 0.5, 0.01, False).phase == ContactPhase.CONFIRMED
    det.start(20.0)  # a new clock (the descent from the alignment gate): its own bound
    assert not det.update(27.9, 0.5, -0.1, 0.9, 0.01, False).timed_out
    assert det.update(28.1, 0.5, -0.1, 0.9, 0.01, False).timed_out


def test_config_is_validated_naming_the_field() -> None:
    with pytest.raises(ValueError, match=r"touchdown\.max_thrust_ratio"):
        TouchdownConfig(max_thrust_ratio=1.2)
    with pytest.raises(ValueError, match=r"touchdown\.confirm_s"):
        TouchdownConfig(confirm_s=0.0)


def _support(samples: list[tuple[float, float, float, float]]) -> list[bool]:
    from companion.touchdown import SupportWitness

    w = SupportWitness()
    return [w.update(*s) for s in samples]


def test_held_on_the_pad_at_idle_thrust_for_hold_s_is_support() -> None:
    from companion.touchdown import SupportConfig

    hold = SupportConfig().hold_s
    dt = 0.02
    n = round(1.5 * hold / dt)
    # 0.17 x hover thrust (the settle), height wobbling 1 cm, still: carried by the pad
    got = _support([(k * dt, 0.01 * math.sin(k), 0.01, 0.17) for k in range(n)])
    first = got.index(True)
    assert first * dt == pytest.approx(hold, abs=dt)  # not before hold_s
    assert all(got[first:])


def test_free_fall_at_idle_thrust_is_never_support() -> None:
    """Airborne at 0.17 x hover thrust the vehicle falls at 0.83 g: by the witness's checks it can
    never look supported, however the window is cut (speed and height change both give it away)."""
    dt, g = 0.02, 9.81 * 0.83
    z0 = 0.3
    samples = [(k * dt, z0 - 0.5 * g * (k * dt) ** 2, -g * k * dt, 0.17) for k in range(60)]
    assert not any(_support(samples))
    # a biased velocity estimate that reads "still" while the height keeps falling
    samples = [(k * dt, z0 - 0.5 * g * (k * dt) ** 2, 0.0, 0.17) for k in range(60)]
    assert not any(_support(samples))


@pytest.mark.parametrize(
    ("ratio", "vz", "why"),
    [(0.6, 0.0, "thrust"), (0.17, 0.3, "moving"), (float("nan"), 0.0, "not finite")],
)
def test_support_needs_low_thrust_and_stillness(ratio: float, vz: float, why: str) -> None:
    from companion.touchdown import SupportWitness

    w = SupportWitness()
    assert not any(w.update(k * 0.05, 0.0, vz, ratio) for k in range(60))
    assert why in w.reason
