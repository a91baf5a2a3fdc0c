"""Mock profiles (TOML), the EKF-like estimate errors, PX4's land detector logic and PX4's extra
traffic, each on its own (the closed-loop PX4 behaviour is in test_mock_px4_sih.py)."""

from __future__ import annotations

import os
import struct
from pathlib import Path

import numpy as np
import pytest

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as m
from pymavlink.dialects.v20 import development
from pymavlink.generator.mavcrc import x25crc

from mav_link.mock import px4_traffic as px4tr
from mav_link.mock.estimator import EstimateErrors
from mav_link.mock.land_detector import Hysteresis, LandDetectorInput, MulticopterLandDetector
from mav_link.mock.profile import EstimatorSpec, Px4LandDetector, list_profiles, load_profile, parse_profile
from mav_link.mock.sih import normalized_mix
from planning.errors import InputError

DATA = Path(__file__).resolve().parents[2] / "sitl_tests" / "data"


def test_shipped_profiles_load_with_pxs_values() -> None:
    assert {"ideal", "px4-sih"} <= set(list_profiles())
    p = load_profile("px4-sih")
    assert p.vehicle_model == "sih" and p.land_detector == "px4" and p.px4_traffic
    assert p.airframe.mass_kg == 1.0 and p.airframe.rotor_thrust_max_n == 5.0  # SIH_MASS, SIH_T_MAX
    assert p.controller.att_p[0] == 4.0 and p.controller.rate_p[0] == 0.15  # MC_ROLL_P, MC_ROLLRATE_P
    assert p.estimator.kind == "gps" and p.with_estimator("vision").estimator.kind == "vision"
    i = load_profile("ideal")
    assert i.vehicle_model == "ideal" and i.estimator.kind == "truth" and not i.px4_traffic


@pytest.mark.parametrize(
    "text, message",
    [
        ('[vehicle]\nmodel = "sih"\nmass_kg = -1\n', "vehicle.mass_kg = -1: must be in (0, 100]"),
        (
            '[vehicle]\nmodel = "sih"\nmass_kg = 3.0\n',
            "vehicle.rotor_thrust_max_n = 5: four rotors cannot lift 3 kg",
        ),
        ('[vehicle]\nmodel = "jet"\n', "vehicle.model = 'jet': must be one of ideal, sih"),
        ('[vehicle]\nmodel = "sih"\nwings = 2\n', "vehicle.wings: unknown key"),
        ('[vehicle]\nmodel = "sih"\n[px4]\nMC_ROLL_P = 40\n', "px4.MC_ROLL_P = 40: must be in [0, 12]"),
        (
            '[vehicle]\nmodel = "sih"\n[px4]\nIMU_GYRO_CUTOFF = 200\n',
            "px4.IMU_GYRO_CUTOFF = 200: must be below half",
        ),
        (
            '[vehicle]\nmodel = "sih"\n[estimator]\nkind = "gps"\norigin_z_range_m = [0.3, -0.3]\n',
            "estimator.origin_z_range_m = [0.3, -0.3]: must be [low, high]",
        ),
        ('[vehicle]\nmodel = "ideal"\n[land_detector]\nkind = "px4"\n', "land_detector.kind = 'px4': needs"),
        ("[vehicle\n", "not valid TOML"),
        ("name = 1\n[vehicle]\nmodel = 'ideal'\n", "name = 1: must be a string"),
    ],
)
def test_bad_profile_names_the_field_and_the_rule(text: str, message: str) -> None:
    with pytest.raises(InputError) as exc:
        parse_profile(text, "test")
    assert message in str(exc.value)


def test_missing_profile_lists_the_shipped_ones(tmp_path: Path) -> None:
    with pytest.raises(InputError, match="not a shipped name \\(ideal, px4-sih, px4-sih-ekf\\)"):
        load_profile(str(tmp_path / "nope.toml"))
    f = tmp_path / "mine.toml"
    f.write_text('name = "mine"\n[vehicle]\nmodel = "sih"\nmass_kg = 1.2\n')
    assert load_profile(str(f)).airframe.mass_kg == 1.2


def test_normalized_mix_matches_pxs_allocation_rule() -> None:
    mix = normalized_mix()
    assert np.allclose(mix[:, 0], 1.0)  # collective thrust 1 -> every rotor 1
    for col in (1, 2):  # roll, pitch: RMS sqrt(2) over the rotors, i.e. entries +-1/sqrt(2)
        assert np.sqrt(np.mean(mix[:, col] ** 2) * 2) == pytest.approx(1.0)
        assert mix[:, col].sum() == pytest.approx(0.0)
    assert np.max(mix[:, 3]) == pytest.approx(1.0) and mix[:, 3].sum() == pytest.approx(0.0)
    # the four columns are independent: every wrench is reachable
    assert np.linalg.matrix_rank(mix) == 4


GPS = EstimatorSpec("gps", (0.03, 0.05), (0.05, 0.05), (0.08, 0.1), (0.08, 0.05), 20.0, 0.06, (-0.5, 0.25))


def test_estimate_errors_are_seeded_independent_and_slowly_varying() -> None:
    a = EstimateErrors(GPS, np.random.default_rng(1))
    b = EstimateErrors(GPS, np.random.default_rng(1))
    c = EstimateErrors(GPS, np.random.default_rng(2))
    ta = [a.errors(0.02 * k)[0] for k in range(500)]
    tb = [b.errors(0.02 * k)[0] for k in range(500)]
    tc = [c.errors(0.02 * k)[0] for k in range(500)]
    assert np.array_equal(ta, tb)  # same seed, same errors
    assert not np.allclose(ta, tc)
    za = np.array([e[2] for e in ta])
    assert -0.5 - 0.4 < za.mean() < 0.25 + 0.4
    assert za.mean() == pytest.approx(a.ground_local_z_m, abs=0.4)
    # the same instant asked twice gives one draw (all messages of an instant agree)
    assert np.array_equal(a.errors(10.0)[0], a.errors(10.0)[0])
    # slowly varying: over 10 s the bias moves less than the white noise would let a fresh draw
    lag = np.array(ta[250:]) - np.array(ta[:250])
    assert np.std(lag[:, 2]) < 0.2


def test_truth_spec_adds_only_white_noise() -> None:
    e = EstimateErrors(
        EstimatorSpec(pos_noise_m=(0.0, 0.0), vel_noise_mps=(0.0, 0.0)), np.random.default_rng(0)
    )
    dp, dv = e.errors(1.0)
    assert np.allclose(dp, 0.0) and np.allclose(dv, 0.0)


def test_hysteresis_turns_true_late_and_false_at_once() -> None:
    h = Hysteresis(False, 0.3)
    assert not h.update(True, 0.0) and not h.update(True, 0.29) and h.update(True, 0.3)
    assert not h.update(False, 0.31)


def _inp(**kw: object) -> LandDetectorInput:
    base = dict(
        armed=True,
        thrust=0.085,
        vel_est_enu_mps=(0.0, 0.0, 0.0),
        rates_flu_radps=(0.0, 0.0, 0.0),
        specific_force_mps2=9.8,
        climb_rate_control=False,
        descending=False,
        hover_thrust=0.49,
        hover_valid=True,
    )
    base.update(kw)
    return LandDetectorInput(**base)  # type: ignore[arg-type]


def _landed_after(inp: LandDetectorInput, seconds: float = 3.0) -> float | None:
    ld = MulticopterLandDetector(Px4LandDetector(), initial_landed=False)
    for k in range(int(seconds / 0.02) + 1):
        if ld.update(0.02 * k, inp):
            return 0.02 * k
    return None


def test_land_detector_conditions_under_offboard_attitude_control() -> None:
    t = _landed_after(_inp())
    assert t is not None and t == pytest.approx(1.0, abs=0.05)  # three stages of 1/3 s
    assert _landed_after(_inp(thrust=0.1), 20.0) is None  # above MPC_MANTHR_MIN + 0.01
    assert _landed_after(_inp(rates_flu_radps=(0.4, 0.0, 0.0)), 20.0) is None  # rocking > 20 deg/s
    assert _landed_after(_inp(vel_est_enu_mps=(0.0, 0.0, -0.3)), 20.0) is None  # still sinking
    assert _landed_after(_inp(specific_force_mps2=0.5), 20.0) is None  # free fall
    assert _landed_after(_inp(armed=False)) is not None


def test_land_detector_under_climb_rate_control_needs_a_commanded_descent() -> None:
    assert _landed_after(_inp(climb_rate_control=True, thrust=0.12), 20.0) is None
    assert _landed_after(_inp(climb_rate_control=True, thrust=0.12, descending=True)) is not None


def _frames_in(path: Path, ids: set[int]) -> list[bytes]:
    data = path.read_bytes()
    i, out = 0, []
    while i + 8 < len(data):
        i += 8
        ln, incf = data[i + 1], data[i + 2]
        mid = data[i + 7] | data[i + 8] << 8 | data[i + 9] << 16
        tot = 12 + ln + (13 if incf & 1 else 0)
        if mid in ids:
            out.append(data[i : i + tot])
        i += tot
    return out


@pytest.mark.parametrize(
    "d", [px4tr.LINK_NODE_STATUS, px4tr.TIME_ESTIMATE_TO_TARGET, px4tr.EVENT, px4tr.CURRENT_EVENT_SEQUENCE]
)
def test_raw_messages_carry_the_crc_extra_of_pxs_recorded_packets(d: px4tr.MessageDef) -> None:
    frames = _frames_in(DATA / "px4_sih_steps.tlog", {d.msgid})
    assert frames, d.name
    for fr in frames:
        ln = fr[1]
        crc = x25crc(fr[1 : 10 + ln])
        crc.accumulate([d.crc_extra])
        assert crc.crc == struct.unpack("<H", fr[10 + ln : 12 + ln])[0]

    class Mav:
        seq, srcSystem, srcComponent = 9, 1, 1

    buf = px4tr.RawMessage(d).pack(Mav())
    assert buf[0] == 0xFD and (buf[7] | buf[8] << 8 | buf[9] << 16) == d.msgid
    crc = x25crc(buf[1 : 10 + buf[1]])
    crc.accumulate([d.crc_extra])
    assert crc.crc == struct.unpack("<H", buf[10 + buf[1] :])[0]


def test_common_decoder_sees_the_extra_traffic_as_unknown_and_development_decodes_current_mode() -> None:
    from mav_link.mock.px4_behaviour import MockConfig, MockWorld

    w = MockWorld(MockConfig(profile=load_profile("px4-sih")))
    mav_tx = m.MAVLink(None, srcSystem=1, srcComponent=1)
    bufs = []
    for o in w.advance(7.0):
        if o.src_system == 1:
            bufs.append(bytes(o.msg.pack(mav_tx)))
    ids = [b[7] | b[8] << 8 | b[9] << 16 for b in bufs]
    for mid, hz in px4tr.STREAMS_HZ.items():
        assert ids.count(mid) == pytest.approx(7.0 * hz, abs=1.5), mid
    dev = development.MAVLink(None)
    cm = [dev.decode(bytearray(b)) for b, i in zip(bufs, ids, strict=True) if i == 436]
    assert cm and all(x.custom_mode == w.custom_mode() for x in cm)
    common = m.MAVLink(None)
    common.robust_parsing = True
    unknown = [common.parse_char(bytearray(b)) for b, i in zip(bufs, ids, strict=True) if i in (8, 380, 411)]
    assert unknown and all(x is not None and x.get_type().startswith("UNKNOWN") for x in unknown)


def test_px4_sih_reports_a_lost_mission_computer_once_after_its_heartbeats_stop() -> None:
    from mav_link.mock.px4_behaviour import MockConfig, MockWorld

    w = MockWorld(MockConfig(profile=load_profile("px4-sih")))
    tx = m.MAVLink(None, srcSystem=1, srcComponent=191)
    rx = m.MAVLink(None)
    texts: list[tuple[float, str]] = []
    for k in range(1, 16):  # companion heartbeats at 1 Hz for 3 s, then silence
        if k <= 3:
            hb = m.MAVLink_heartbeat_message(m.MAV_TYPE_ONBOARD_CONTROLLER, 8, 0, 0, 4, 3)
            w.handle(rx.parse_buffer(hb.pack(tx))[0], float(k))
        texts += [
            (float(k), str(o.msg.text)) for o in w.advance(float(k)) if o.msg.get_type() == "STATUSTEXT"
        ]
    lost = [t for t, text in texts if text == "Connection to mission computer lost"]
    assert len(lost) == 1 and 3.0 + 5.0 < lost[0] <= 3.0 + 5.0 + 1.0  # COM_OBC_LOSS_T = 5 s


@pytest.mark.parametrize("estimator, pos_std", [("gps", (0.2, 0.3)), ("vision", (0.01, 0.01))])
def test_odometry_reports_the_estimate_s_covariance_as_px4_does(
    estimator: str, pos_std: tuple[float, float]
) -> None:
    from mav_link.mock.px4_behaviour import MockConfig, MockWorld

    prof = load_profile("px4-sih").with_estimator(estimator)  # type: ignore[arg-type]
    w = MockWorld(MockConfig(profile=prof))
    od = [o.msg for o in w.advance(0.5) if o.src_system == 1 and o.msg.get_type() == "ODOMETRY"]
    assert od
    pc = od[-1].pose_covariance
    assert np.sqrt([pc[0], pc[6], pc[11]]) == pytest.approx([pos_std[0], pos_std[0], pos_std[1]], rel=1e-5)
