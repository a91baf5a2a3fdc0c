"""Pad-relative uncertainty (companion.relative): shared frame vs two independent EKFs."""

from __future__ import annotations

import math

import pytest

from companion.relative import RelativeStateConfig, pad_uncertainty
from mav_link.states import FrameSource

CFG = RelativeStateConfig()


def test_mocap_grade_shared_frame_allows_the_descent() -> None:
    # external vision: each EKF ~1 cm, one origin (what the paper flew with)
    u = pad_uncertainty((0.01, 0.01, 0.01), (0.012, 0.012, 0.01), FrameSource.LOCAL_NED)
    assert u.shared_frame
    assert u.vertical_m == pytest.approx(math.hypot(0.01, 0.01))
    assert u.horizontal_m == pytest.approx(math.hypot(0.01, 0.012))
    assert u.descent_refusal(CFG) == ""


def test_gps_through_global_positions_is_refused_with_the_reason() -> None:
    # PX4 SIH with GPS, EKF2's own covariances as recorded (sitl_tests/data tlog): 0.21 m / 0.076 m
    u = pad_uncertainty((0.21, 0.21, 0.076), (0.21, 0.21, 0.069), FrameSource.GLOBAL_VIA_ORIGIN)
    assert not u.shared_frame
    # the inter-frame bias dominates: sqrt(0.076^2 + 0.069^2 + 0.3^2)
    assert u.vertical_m == pytest.approx(math.sqrt(0.076**2 + 0.069**2 + 0.3**2))
    why = u.descent_refusal(CFG)
    assert "pad height known to +-0.32 m" in why and "independent frames" in why


def test_even_a_shared_frame_with_gps_grade_estimates_is_refused() -> None:
    # same GPS_GLOBAL_ORIGIN but each EKF on GPS: no bias term, yet 0.21 m horizontal each
    u = pad_uncertainty((0.21, 0.21, 0.03), (0.21, 0.21, 0.03), FrameSource.LOCAL_NED)
    assert "pad position known to +-0.30 m" in u.descent_refusal(CFG)


def test_no_covariance_counts_as_unknown_never_as_precise() -> None:
    u = pad_uncertainty(None, (0.01, 0.01, 0.01), FrameSource.LOCAL_NED)
    assert u.vertical_m >= CFG.unknown_std_m
    assert "no covariance" in u.basis and u.descent_refusal(CFG)
    u = pad_uncertainty((math.nan, 0.0, 0.0), (0.01, 0.01, 0.01), FrameSource.LOCAL_NED)
    assert u.vertical_m >= CFG.unknown_std_m


def test_config_names_the_bad_field() -> None:
    with pytest.raises(ValueError, match=r"relative_state\.max_vertical_std_m"):
        RelativeStateConfig(max_vertical_std_m=-1.0)
