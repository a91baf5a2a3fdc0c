"""The ``px4-sih`` mock behaves like genuine PX4 where the service met PX4 and failed (issue 9).

Each test drives a :class:`MockWorld` through MAVLink messages as a companion would (arm, OFFBOARD,
SET_ATTITUDE_TARGET type_mask 7) and judges what a client receives (LOCAL_POSITION_NED,
GLOBAL_POSITION_INT, GPS_GLOBAL_ORIGIN, EXTENDED_SYS_STATE, HEARTBEAT), against the facts measured
on PX4 SITL (shared/PX4-SITL.md; sitl_tests/data/px4_sih_steps*.tlog):

* PX4's local z = 0 is the EKF origin, not the ground (-0.50 .. +0.23 m across starts);
* the carrier's pad height through its GLOBAL_POSITION_INT and the lander's origin disagrees with
  the lander's own ground height by tenths of a metre (two independent EKFs); with mocap-grade
  external vision by millimetres;
* under OFFBOARD attitude control, tilt or thrust still commanded after contact: no ON_GROUND;
  level at thrust 0.085: ON_GROUND about a second later (PX4 measured 1.1 s; 2.4 s after a tilt
  on the ground in the recording), then "disarmed by landing" COM_DISARM_LAND (2 s) after it.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pytest

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as m

from mav_link import frames
from mav_link.mock.profile import load_profile
from mav_link.mock.px4_behaviour import MockConfig, MockWorld
from mav_link.mock.vehicle import Disturbances
from mav_link.states import LandedState
from planning.carrier import StaticCarrier
from planning.model import QuadrotorParams

ON_GROUND = int(LandedState.ON_GROUND)


@dataclass
class Seen:
    """What a client received, by message type: (t, msg)."""

    msgs: dict[str, list[tuple[float, Any]]] = field(default_factory=dict)

    def add(self, t: float, sysid: int, msg: Any) -> None:
        self.msgs.setdefault(f"{sysid}:{msg.get_type()}", []).append((t, msg))

    def get(self, sysid: int, typ: str) -> list[tuple[float, Any]]:
        return self.msgs.get(f"{sysid}:{typ}", [])


class Companion:
    """Drives a MockWorld at 50 Hz with SET_ATTITUDE_TARGET, like the service does."""

    def __init__(self, world: MockWorld) -> None:
        self.w = world
        self.seen = Seen()
        self.tx = m.MAVLink(None, srcSystem=1, srcComponent=191)
        self.rx = m.MAVLink(None)
        self.t = 0.0

    def _send(self, msg: Any) -> None:
        for o in self.w.handle(self.rx.parse_buffer(msg.pack(self.tx))[0], self.t):
            self.seen.add(self.t, o.src_system, o.msg)

    def command(self, cmd: int, *p: float) -> None:
        pp = [*p, 0, 0, 0, 0, 0, 0, 0][:7]
        self._send(m.MAVLink_command_long_message(1, 1, cmd, 0, *pp))

    def fly(self, duration_s: float, roll_deg: float = 0.0, thrust: float = 0.5) -> None:
        q = frames.quat_ned_frd_from_euler(math.radians(roll_deg), 0.0, 0.0)
        t_end = self.t + duration_s
        while self.t < t_end - 1e-9:
            self.t = round(self.t + 0.02, 6)
            self._send(
                m.MAVLink_set_attitude_target_message(0, 1, 1, 7, [float(c) for c in q], 0, 0, 0, thrust)
            )
            for o in self.w.advance(self.t):
                self.seen.add(self.t, o.src_system, o.msg)

    def engage(self) -> None:
        self.fly(1.0, thrust=0.0)
        self.command(400, 1.0)
        self.command(176, 1, 6, 0)
        assert self.w.armed and self.w.mode == (6, 0)

    def landed_states(self, since: float) -> list[tuple[float, int]]:
        return [(t, int(x.landed_state)) for t, x in self.seen.get(1, "EXTENDED_SYS_STATE") if t >= since]


def px4_world(
    seed: int = 0,
    *,
    estimator: str = "gps",
    airborne_z: float | None = None,
    carrier_origin_offset: tuple[float, float, float] | None = None,
) -> MockWorld:
    prof = load_profile("px4-sih")
    if estimator != "gps":
        prof = prof.with_estimator(estimator)  # type: ignore[arg-type]
    x0 = QuadrotorParams().hover_state([0.0, 0.0, airborne_z if airborne_z is not None else 0.0])
    off = np.array([3.0, 0.0, 0.0]) if carrier_origin_offset is None else np.array(carrier_origin_offset)
    return MockWorld(
        MockConfig(
            start_state=x0,
            carrier=StaticCarrier((3.0, 0.0, 0.0)),
            disturbances=Disturbances(drag_coeff_n_per_mps=0.0, motor_time_constant_s=0.0),
            start_on_ground=airborne_z is None,
            profile=prof,
            hover_thrust_normalized=0.5,
            seed=seed,
            carrier_origin_offset_enu_m=off,
        )
    )


def test_local_origin_is_not_the_ground_and_differs_between_starts() -> None:
    ground_z = []
    for seed in range(12):
        c = Companion(px4_world(seed))
        c.fly(2.0, thrust=0.0)  # disarmed on the ground
        zs = [-float(x.z) for t, x in c.seen.get(1, "LOCAL_POSITION_NED") if t > 1.0]
        ground_z.append(float(np.mean(zs)))
    g = np.array(ground_z)
    # PX4: the ground read -0.50 .. +0.23 m in local z (up) across starts
    assert np.all((g > -0.8) & (g < 0.55)), g  # the profile: U(-0.5, 0.25) + a 0.1 m bias
    assert np.mean(np.abs(g) > 0.05) >= 0.5, g  # mostly visibly off zero
    assert g.max() - g.min() > 0.3, g  # and different from start to start


def _pad_height_via_global(c: Companion) -> float:
    """The carrier's height in the lander's local frame through its GLOBAL_POSITION_INT and the
    lander's GPS_GLOBAL_ORIGIN, minus the lander's own local height (both at rest on the ground)."""
    org = next(x for _, x in c.seen.get(1, "GPS_GLOBAL_ORIGIN"))
    lander_z = np.mean([-float(x.z) for t, x in c.seen.get(1, "LOCAL_POSITION_NED") if t > 1.0])
    alts = [x.alt / 1000.0 for t, x in c.seen.get(2, "GLOBAL_POSITION_INT") if t > 1.0]
    pad_local = float(np.mean(alts)) - org.altitude / 1000.0
    return pad_local - float(lander_z)


def test_pad_height_from_two_independent_estimates_disagrees_by_tenths_with_gps_not_with_vision() -> None:
    gps = []
    vision = []
    for seed in range(10):
        c = Companion(px4_world(seed))
        c.fly(2.0, thrust=0.0)
        gps.append(_pad_height_via_global(c))
        c = Companion(px4_world(seed, estimator="vision", carrier_origin_offset=(0.0, 0.0, 0.0)))
        c.fly(2.0, thrust=0.0)
        vision.append(_pad_height_via_global(c))
    g, v = np.abs(np.array(gps)), np.abs(np.array(vision))
    # truth: the carrier sits on the same ground (0 m). PX4 with GPS: -0.28 .. +0.49 m at rest
    assert g.max() > 0.2 and np.median(g) > 0.05, gps
    assert g.max() < 1.0, gps
    # mocap-grade external vision, one shared frame (PX4: 0.3-0.5 cm on the ground)
    assert v.max() < 0.02, vision


def _descend_to_ground(c: Companion) -> float:
    """Open loop at thrust 0.46 from 1.5 m until the vehicle is on the ground; returns that time."""
    for _ in range(400):
        c.fly(0.1, thrust=0.46)
        if c.w.vehicle.on_ground:
            return c.t
    pytest.fail("never reached the ground")


@pytest.mark.parametrize("roll_deg, thrust", [(20.0, 0.3), (0.0, 0.1)])
def test_no_on_ground_while_tilt_or_thrust_is_still_commanded_after_contact(
    roll_deg: float, thrust: float
) -> None:
    c = Companion(px4_world(1, airborne_z=1.5))
    c.engage()
    t_contact = _descend_to_ground(c)
    c.fly(15.0, roll_deg=roll_deg, thrust=thrust)
    states = c.landed_states(t_contact)
    assert states and all(s != ON_GROUND for _, s in states), states[-3:]
    assert c.w.armed
    # a companion's disarm is refused while PX4 does not consider itself landed
    c.command(400, 0.0)
    acks = [x for _, x in c.seen.get(1, "COMMAND_ACK") if x.command == 400]
    assert acks[-1].result == m.MAV_RESULT_DENIED and c.w.armed
    assert "Disarming denied: not landed" in [str(x.text) for _, x in c.seen.get(1, "STATUSTEXT")]
    if roll_deg:
        # SIH lets the airframe tilt on the ground: it sits tilted, not level
        x = c.w.vehicle.true_state
        tilt = math.degrees(math.acos(max(-1.0, min(1.0, 1 - 2 * (x[7] ** 2 + x[8] ** 2)))))
        assert tilt > 5.0, tilt


def test_level_at_thrust_0085_after_contact_gives_on_ground_then_disarm_by_landing() -> None:
    c = Companion(px4_world(2, airborne_z=1.5))
    c.engage()
    _descend_to_ground(c)
    c.fly(5.0, roll_deg=10.0, thrust=0.3)  # tilt commanded on the ground, as recorded on PX4
    t_level = c.t
    c.fly(8.0, roll_deg=0.0, thrust=0.085)
    on_ground = [t for t, s in c.landed_states(t_level) if s == ON_GROUND]
    assert on_ground, "no ON_GROUND at level attitude and thrust 0.085"
    dt_on_ground = on_ground[0] - t_level
    # PX4 (recorded after the same tilt on the ground): ON_GROUND 2.4 s after the level 0.085 began;
    # 1.1 s without a tilt before it (PX4-SITL.md); the land detector alone takes 1 s
    assert 1.0 <= dt_on_ground <= 3.0, dt_on_ground
    assert not c.w.armed
    texts = [str(x.text) for _, x in c.seen.get(1, "STATUSTEXT")]
    assert "Disarmed by landing" in texts
    disarm_t = next(t for t, text in c.w.events if text.startswith("disarmed (by landing)"))
    assert disarm_t - on_ground[0] == pytest.approx(2.0, abs=0.25)  # COM_DISARM_LAND


def test_a_static_carrier_on_the_ground_reports_like_a_parked_px4() -> None:
    c = Companion(px4_world(0))
    c.fly(2.5, thrust=0.0)
    hb = [x for _, x in c.seen.get(2, "HEARTBEAT")]
    assert hb and all(not (int(x.base_mode) & 128) for x in hb)  # disarmed
    assert all(int(x.landed_state) == ON_GROUND for _, x in c.seen.get(2, "EXTENDED_SYS_STATE"))
    # the ideal mock's carrier is always an armed, flying OFFBOARD vehicle
    w = MockWorld(MockConfig(carrier=StaticCarrier((3.0, 0.0, 0.0))))
    out = w.advance(1.5)
    assert any(
        o.src_system == 2 and o.msg.get_type() == "HEARTBEAT" and int(o.msg.base_mode) & 128 for o in out
    )


@pytest.mark.parametrize("profile", ["px4-sih", "ideal"])
def test_an_airborne_start_in_wind_is_a_settled_position_hold(profile: str) -> None:
    """Airborne in AUTO.LOITER at t = 0 means PX4 has been holding in the mean wind a while: tilted
    against its drag (SIH: 1 N per m/s on 1 kg, 2 m/s of wind is 2 m/s^2: 11.5 deg), the velocity
    integral holding it, so the vehicle stays where it is instead of drifting off at the start."""
    from companion.virtual import mock_world
    from planning.geometry import quat_to_rotmat

    extra = ["--drag", "0.6"] if profile == "ideal" else []
    w = mock_world(["--scenario", "paper-1", "--profile", profile, "--wind", "2", "--gust", "0", *extra])
    x0 = w.vehicle.true_state.copy()
    zb = quat_to_rotmat(x0[6:10])[:, 2]
    g = 9.81
    mass = w.profile.airframe.mass_kg if profile == "px4-sih" else w.cfg.params.mass_kg
    drag = w.profile.airframe.drag_n_per_mps if profile == "px4-sih" else 0.6
    assert g * zb[0] / zb[2] == pytest.approx(-drag * 2.0 / mass, rel=0.02)  # leans into the wind
    w.advance(3.0)
    x = w.vehicle.true_state
    assert np.linalg.norm(x[0:2] - x0[0:2]) < 0.05 and np.linalg.norm(x[3:6]) < 0.05


def test_px4s_velocity_integral_takes_a_hold_back_to_its_point_in_a_risen_wind() -> None:
    """A hold whose integral starts empty (the wind has just risen) is blown off, then brought back
    by MPC_XY_VEL_I_ACC: a P-only cascade would sit drag / (MPC_XY_P MPC_XY_VEL_P_ACC) = 1.2 m
    downwind for good."""
    from companion.virtual import mock_world

    w = mock_world(["--scenario", "paper-1", "--profile", "px4-sih", "--wind", "2", "--gust", "0"])
    p0 = w.vehicle.true_state[0:3].copy()
    w._vel_int[:] = 0.0
    worst = 0.0
    for k in range(1, 301):
        w.advance(0.1 * k)
        worst = max(worst, float(w.vehicle.true_state[0] - p0[0]))
    assert worst > 0.3  # blown off first
    assert abs(float(w.vehicle.true_state[0] - p0[0])) < 0.1  # and back after 30 s


def test_rtl_climbs_to_px4s_return_altitude_flies_home_then_lands_never_descending_on_the_way() -> None:
    """PX4's RTL (RTL::computeReturnAltitude, RtlDirect) 1.5 m from home at 1 m: within NAV_ACC_RAD
    the return altitude is home + 2 x 1.5 m; it climbs there, flies home and lands vertically at
    MPC_LAND_SPEED. The mock once descended while flying home and met the ground at 1.4-1.6 m/s
    moving sideways (genuine PX4's RTL met it at 0.65-0.77 m/s)."""
    w = px4_world(airborne_z=1.0)
    c = Companion(w)
    c.fly(0.5, thrust=0.5)  # not OFFBOARD: PX4 holds, the setpoints are ignored
    w.home_enu_m = np.array([1.5, 0.0, 0.0])
    c.command(20)  # MAV_CMD_NAV_RETURN_TO_LAUNCH
    track = []
    while c.t < 20.0 and not w.vehicle.on_ground:
        c.t = round(c.t + 0.02, 6)
        w.advance(c.t)
        track.append(w.vehicle.true_state[0:6].copy())
    xs = np.array(track)
    assert w.vehicle.on_ground and np.linalg.norm(xs[-1, 0:2] - w.home_enu_m[0:2]) < 0.2
    assert max(xs[:, 2]) == pytest.approx(3.0, abs=0.2)
    top = int(np.argmax(xs[:, 2]))
    away = np.linalg.norm(xs[:, 0:2] - w.home_enu_m[0:2], axis=1) > 0.3
    assert np.all(xs[top:][away[top:], 2] > 2.7)  # no descent before home
    assert w.max_ground_impact_mps < 0.8
