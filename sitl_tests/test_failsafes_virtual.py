"""The failsafe matrix in-process: the guidance core against the mock's world in virtual time
(:mod:`companion.virtual`: real MAVLink bytes in memory, the service's planner in process with a
fixed modelled compute time, faults as the UDP fault proxy injects them). Deterministic and faster
than real time; each flight ends in its documented state, checked on typed events and on the
mock's own truth (touchdown, crash), and every setpoint sent is checked as on the wire.

The real-UDP flights in ``test_service.py`` stay as smoke tests of the asyncio shell.
"""

from __future__ import annotations

import dataclasses
import itertools
import math
import re
import secrets
from collections.abc import Callable
from typing import Any

import numpy as np
import pytest

from companion.config import config_from_dict
from companion.safety import yaw_of
from companion.virtual import Faults, GcsMessage, SentSetpoint, VirtualFlight, mock_world, with_airframe
from planning.model import quat_from_z_axis
from sitl_tests.pilot_texts import assert_carrier_lost_texts, assert_landing_texts

pytestmark = pytest.mark.slow

MAX_TILT_DEG = 35.0  # the service's default setpoint tilt limit
COMPUTE_S = 0.15  # modelled planner compute time (warm replans here: 100-300 ms)
MAX_TIME_S = 40.0  # a flight's bound of virtual time, unless a test says otherwise
_PLANNERS: dict[str, Any] = {}


def _planner(cfg: Any) -> Any:
    """One warmed-up planner per scenario for the whole module (as the worker keeps one)."""
    from companion.replanner import make_planner

    key = f"{cfg.scenario}|{cfg.vehicle.airframe}|{cfg.limits}"  # what the planner is made of
    if key not in _PLANNERS:
        p = make_planner(cfg)
        p.warm_up()
        _PLANNERS[key] = p
    return _PLANNERS[key]


@dataclasses.dataclass
class Flight:
    report: dict[str, Any]
    setpoints: list[SentSetpoint]
    gcs: list[GcsMessage]  # the pilot's messages as they reached the vehicle (forwarded to the GCS)

    @property
    def texts(self) -> list[tuple[int, str]]:
        return [(g.severity, g.text) for g in self.gcs if g.severity is not None]

    @property
    def failsafe_faults(self) -> list[str]:
        return [f["fault"] for f in self.report["failsafes"]]

    def kinds(self, kind: str, **fields: Any) -> list[dict[str, Any]]:
        """Typed events of ``kind`` whose fields match."""
        return [
            e
            for e in self.report["event_log"]
            if e["kind"] == kind and all(e.get(k) == v for k, v in fields.items())
        ]

    @property
    def transitions(self) -> list[str]:
        return [m["to"] for m in self.report["mission"]]


def _assert_setpoints_valid(sps: list[SentSetpoint]) -> None:
    """The rule that holds in every flight: no invalid setpoint left (as on the wire)."""
    for sp in sps:
        assert sp.type_mask == 7, sp
        assert all(math.isfinite(v) for v in sp.q_ned_frd_wxyz) and math.isfinite(sp.thrust), sp
        w, x, y, z = sp.q_ned_frd_wxyz
        n2 = w * w + x * x + y * y + z * z
        assert abs(math.sqrt(n2) - 1.0) < 1e-3, sp
        assert 0.0 <= sp.thrust <= 1.0, sp
        tilt = math.degrees(math.acos(max(-1.0, min(1.0, 1.0 - 2.0 * (x * x + y * y) / n2))))
        assert tilt <= MAX_TILT_DEG + 0.05, sp


_NOMINAL: dict[str, Flight] = {}  # scenario -> its nominal flight, flown once per worker


@pytest.fixture
def fly() -> Callable[..., Flight]:
    def run(
        scenario: str = "paper-4",
        *,
        faults: Faults | None = None,
        config: dict[str, Any] | None = None,
        mock_args: tuple[str, ...] = (),
        max_time_s: float = MAX_TIME_S,
        compute_s: float = COMPUTE_S,
        signing_key: bytes | None = None,
        fresh: bool = False,
    ) -> Flight:
        """One flight; the nominal one of a scenario (no fault, default config and mock) is flown
        once and shared by the tests that read it (flights are deterministic:
        ``test_a_flight_is_deterministic`` flies one ``fresh`` against the shared one)."""
        nominal = (faults, config, mock_args, max_time_s, compute_s, signing_key) == (
            None,
            None,
            (),
            MAX_TIME_S,
            COMPUTE_S,
            None,
        )
        if nominal and not fresh and scenario in _NOMINAL:
            return _NOMINAL[scenario]
        cfg = config_from_dict(with_airframe({"scenario": scenario, **(config or {})}, mock_args))
        world = mock_world(["--scenario", scenario, *mock_args])
        vf = VirtualFlight(
            cfg, world, compute_s=compute_s, faults=faults, planner=_planner(cfg), signing_key=signing_key
        )
        rep = vf.run(max_time_s)
        _assert_setpoints_valid(vf.setpoints)
        flight = Flight(rep, vf.setpoints, vf.gcs)
        if nominal and not fresh:
            _NOMINAL[scenario] = flight
        return flight

    return run


def _landed_well(f: Flight, max_error_m: float = 0.25, max_speed_mps: float = 0.5) -> None:
    """Landed: the core says so, the mock saw a touchdown on its pad and no crash."""
    r = f.report
    assert r["final_state"] == "landed", (f.transitions, r["events"][-12:])
    assert r["truth"]["touchdown"] and not r["truth"]["crashed"], r["truth"]
    assert r["touchdown_error_m"] is not None and r["touchdown_error_m"] < max_error_m
    assert r["touchdown_relative_speed_mps"] is not None and r["touchdown_relative_speed_mps"] < max_speed_mps


def _commanded(f: Flight, command: str) -> bool:
    return bool(f.kinds("command", command=command, accepted=True))


def test_paper4_moving_carrier_lands(fly) -> None:
    f = fly("paper-4")
    _landed_well(f)
    r = f.report
    assert r["replans"] >= 1 and r["nmpc_ms"]["p50"] is not None
    # it tracks what it flies: against the mock's truth as well as against its own measurement
    assert r["tracking_rmse_m"] is not None and r["tracking_rmse_m"] < 0.3
    assert r["truth"]["tracking_rmse_m"] < 0.3
    assert r["setpoint_rate_hz"] >= 45.0
    assert r["failsafes"] == [] and r["malformed_messages"] == 0
    assert f.transitions[:4] == ["WAIT_CARRIER", "READY", "APPROACH", "DESCEND"]
    assert f.transitions[-3:] == ["TOUCHDOWN", "DISARM", "LANDED"]
    assert f.kinds("terminal_descent"), "the last metres are the terminal descent"
    # virtual time gives the loop every tick on time: nothing the real-time flights would read as
    # a computer short of time, and no guard had to act in this unhurried landing
    assert r["compute"] == {"starved_ticks": 0, "ladder_drops": 0, "replans_late": 0}, r["compute"]
    assert r["touchdown_guard_ticks"] == 0 and r["deck_guard_ticks"] == 0
    # the pilot's texts, engagement to LANDED, and the distance to the pad at ~2 Hz down to it
    assert_landing_texts(f.texts, r)
    dpad = [g.value for g in f.gcs if g.text == "avc_dpad" and g.value is not None]
    assert len(dpad) >= 2 * 5 and max(dpad) > 1.0 and min(dpad) < 0.3, dpad


def test_rehearsal_on_the_moving_carrier_holds_above_its_pad_then_climbs_away_and_holds(fly) -> None:
    """Issue "Land on genuine PX4": mission.rehearsal_clearance_m flies the whole landing to a point
    that far above the moving pad, holds it there (station keeping judged on the mock's truth),
    climbs away and leaves the vehicle in PX4's HOLD; it never comes near the pad."""
    f = fly("paper-4", config={"mission": {"rehearsal_clearance_m": 0.5, "rehearsal_hold_s": 6.0}})
    r = f.report
    assert r["final_state"] == "rehearsed", (f.transitions, r["events"][-12:])
    assert f.transitions[-4:] == ["DESCEND", "REHEARSE", "CLIMB_AWAY", "REHEARSED"], f.transitions
    assert not r["truth"]["touchdown"] and not r["truth"]["crashed"], r["truth"]
    assert r["truth"]["rehearsal_rms_m"] is not None and r["truth"]["rehearsal_rms_m"] <= 0.10, r["truth"]
    assert r["truth"]["closest_above_pad_m"] > 0.3, r["truth"]  # the clearance (0.5 m) less 0.2
    rh = r["rehearsal"]
    assert rh["clearance_m"] == 0.5 and rh["samples"] >= 6.0 * 45  # 6 s at the 50 Hz control rate
    assert rh["rms_m"] <= 0.10 and rh["max_m"] < 0.3
    assert _commanded(f, "hold") and r["failsafes"] == []
    assert [e for e in f.kinds("notice") if e["message"].startswith("rehearsal: held 0.50 m")]
    assert r["touchdown_error_m"] is None  # nothing was touched


def test_a_rehearsal_point_never_reached_is_bounded_like_a_descent(fly, monkeypatch) -> None:
    """The rehearsal point never counts as reached (injected: a vehicle speed bound no vehicle
    meets): 8 s into the terminal descent (the touchdown detector's bound for a landing) the descent
    is refused, saying how close each check came; with no go-around left the end is PX4's HOLD, in
    the air, the pad never touched."""
    import companion.guidance

    monkeypatch.setattr(companion.guidance, "REHEARSAL_REACHED_MPS", 1e-9)
    cfg = {"mission": {"rehearsal_clearance_m": 0.5, "go_around_attempts": 0}}
    f = fly("paper-4", config=cfg, max_time_s=40.0)
    r = f.report
    assert r["final_state"] == "holding", (f.transitions, r["events"][-12:])
    assert "REHEARSE" not in f.transitions and f.transitions[-2:] == ["ABORT", "HOLD"], f.transitions
    refused = f.kinds("descent_refused")
    assert refused and "rehearsal point not reached 8 s into the descent" in refused[0]["message"]
    # the closest tick: reference at rest at the point, vehicle near it, held only by the speed bound
    m = re.search(
        r"closest: reference ([0-9.]+) m / ([0-9.]+) m/s off the point at rest \(bounds 0.03 / 0.05\), "
        r"vehicle ([0-9.]+) m / ([0-9.]+) m/s \(bounds 0.15 / 1e-09\)",
        refused[0]["message"],
    )
    assert m, refused[0]["message"]
    ref_m, ref_mps, off_m, spd_mps = (float(g) for g in m.groups())
    assert ref_m < 0.03 and ref_mps < 0.05 and off_m < 0.15 and 0.0 < spd_mps < 0.2, m.groups()
    t_terminal = f.kinds("terminal_descent")[0]["t_s"]
    assert 8.0 <= refused[0]["t_s"] - t_terminal < 8.2
    assert _commanded(f, "hold")
    assert not r["truth"]["touchdown"] and not r["truth"]["crashed"]
    assert r["truth"]["closest_above_pad_m"] > 0.3


def test_paper1_static_carrier_lands(fly) -> None:
    _landed_well(fly("paper-1"))


def test_paper2_start_below_the_carrier_lands(fly) -> None:
    f = fly("paper-2")
    _landed_well(f)


def test_paper3_real_flight_vehicle_lands(fly) -> None:
    f = fly("paper-3")
    _landed_well(f)


def test_vehicle_telemetry_cut_half_a_second_in_the_approach_is_ridden_out(fly) -> None:
    """Far from the pad a gap shorter than timeouts.vehicle_hold_s (0.8 s) is ridden out: no
    setpoint leaves while the telemetry is older than timeouts.vehicle_s (0.3 s), PX4 flies the
    last one, and the landing goes on when it is back (the campaign's 0.3-0.5 s dropouts high in
    the approach ended in HOLD)."""
    f = fly(faults=Faults(cut_vehicle=(0.6, 0.5)))
    r = f.report
    assert r["faults"]["dropped_vehicle"] > 0
    assert r["telemetry_gaps"] == 1
    notes = [
        e["message"] for e in r["event_log"] if e["kind"] == "notice" and "telemetry gap" in e["message"]
    ]
    assert len(notes) == 2 and "APPROACH" in notes[0] and "back after" in notes[1], notes
    assert "vehicle_telemetry_lost" not in f.failsafe_faults
    # the stream paused for the gap (0.5 s cut less the 0.3 s the estimate is trusted)
    ts = sorted(sp.t_s for sp in f.setpoints)
    assert max(b - a for a, b in itertools.pairwise(ts)) >= 0.15
    _landed_well(f)


def test_vehicle_telemetry_cut_one_second_holds(fly) -> None:
    """Beyond timeouts.vehicle_hold_s the gap is not ridden out: HOLD, and nothing is streamed
    after the decision (the HOLD command is lost in the cut; PX4's own offboard-loss failsafe,
    1 s after the last setpoint, ends it as surely)."""
    f = fly(faults=Faults(cut_vehicle=(0.6, 1.0)))
    r = f.report
    assert r["faults"]["dropped_vehicle"] > 0
    assert r["final_state"] == "holding", (f.transitions, r["events"][-12:])
    assert "vehicle_telemetry_lost" in f.failsafe_faults
    assert r["telemetry_gaps"] == 1
    assert not r["truth"]["crashed"]
    t_fs = next(x["t_s"] for x in r["failsafes"] if x["fault"] == "vehicle_telemetry_lost")
    assert max(sp.t_s for sp in f.setpoints) - r["faults"]["trigger_offboard_s"] <= t_fs


def test_vehicle_telemetry_cut_in_the_descent_holds_at_once_then_takes_the_vehicle_back(fly) -> None:
    """Near the pad (DESCEND) no gap is ridden out: telemetry older than timeouts.vehicle_s
    (0.3 s) is a HOLD request at once. The telemetry back within timeouts.vehicle_hold_s with
    PX4's last word OFFBOARD, the mission takes the vehicle back at once (a go-around: where the
    cut swallowed the request too, PX4 is still flying the descent's last setpoint; the campaign's
    two-way cut lands, tests/campaign/test_adapter.py). Here only the telemetry is cut: PX4 took
    the HOLD, its next heartbeat says so, and the mission ends in that HOLD (not a pilot's
    override)."""
    nominal = fly()
    moves = {m["to"]: m["t_s"] for m in reversed(nominal.report["mission"])}
    delay = moves["DESCEND"] - moves["APPROACH"] + 0.2  # 0.2 s into the descent
    f = fly(faults=Faults(cut_vehicle=(delay, 0.5)))
    r = f.report
    assert "vehicle_telemetry_lost" in f.failsafe_faults, (f.transitions, r["events"][-12:])
    assert r["telemetry_gaps"] == 0
    back = f.kinds("take_back")
    assert len(back) == 1 and back[0]["old_state"] == "DESCEND", r["events"][-20:]
    assert r["take_backs"] == 1
    hold_s = next(x["t_s"] for x in r["failsafes"] if x["fault"] == "vehicle_telemetry_lost")
    # back 0.5 s after the cut began, 0.2 s after the HOLD decision (+ the telemetry latency)
    assert back[0]["t_s"] - hold_s == pytest.approx(back[0]["measured"], abs=1e-3)
    assert back[0]["measured"] <= 0.3
    ga = f.kinds("go_around")
    assert ga and abs(ga[0]["t_s"] - back[0]["t_s"]) < 1e-6
    assert r["final_state"] == "holding", (f.transitions, r["events"][-12:])
    assert f.transitions[-1] == "HOLD" and "left_offboard" not in f.failsafe_faults
    last = f.kinds("transition")[-1]
    assert last["old_state"] == "GO_AROUND" and "PX4 had taken the HOLD" in last["detail"], last
    assert not r["truth"]["crashed"]


def test_vehicle_telemetry_cut_five_seconds_holds(fly) -> None:
    f = fly(faults=Faults(cut_vehicle=(0.6, 5.0)))
    r = f.report
    assert r["final_state"] == "holding", (f.transitions, r["events"][-12:])
    assert "vehicle_telemetry_lost" in f.failsafe_faults
    assert r["duration_s"] > 5.0
    assert "LANDED" not in f.transitions
    assert not r["truth"]["crashed"]


def test_carrier_telemetry_cut_goes_around_and_lands(fly) -> None:
    f = fly(faults=Faults(cut_carrier=(0.8, 1.5)), max_time_s=60.0)
    r = f.report
    assert r["faults"]["dropped_carrier"] > 0
    assert "carrier_telemetry_lost" in f.failsafe_faults
    assert f.transitions.count("GO_AROUND") == 1
    assert f.kinds("go_around")
    _landed_well(f)
    # what the pilot reads: the CRITICAL text with its reason and decision, then the landing again
    assert_carrier_lost_texts(f.texts, r)
    assert_landing_texts(f.texts, r)


def test_a_signed_link_drops_an_unsigned_intruder_an_unsigned_link_obeys_it(fly) -> None:
    """MAVLink 2 signing: unsigned packets claiming to be the vehicle (a heartbeat in POSCTL, a
    position 70 m away; 50/s from OFFBOARD on, as the fault proxy's --intruder) are each counted as a
    bad signature and dropped on a signed link, and the landing goes on as without them. On an
    unsigned link the same packets end the landing: the core reads PX4 out of OFFBOARD, the pilot's
    (what signing is for). The transport's own signing over real UDP: test_mavlink_transport.py."""
    signed = fly(faults=Faults(intruder_hz=50.0), signing_key=secrets.token_bytes(32))
    r = signed.report
    n = r["faults"]["intruder"]
    assert n > 100, r["faults"]
    assert r["bad_signature"] == n  # every intruder packet, and none of PX4's signed telemetry
    _landed_well(signed)
    assert r["failsafes"] == [] and signed.transitions[-3:] == ["TOUCHDOWN", "DISARM", "LANDED"]
    unsigned = fly(faults=Faults(intruder_hz=50.0))
    assert unsigned.report["bad_signature"] == 0
    ended = unsigned.report["final_state"]
    assert ended != "landed" and "PILOT" in unsigned.transitions, (ended, unsigned.transitions)


def test_a_heartbeat_px4_built_before_it_switched_is_not_a_pilot_leaving_offboard(fly) -> None:
    """Genuine PX4 SITL (2026-12-25, the rehearsal): the ACK of OFFBOARD, then 17 ms later a
    heartbeat still in HOLD, the next one (1 s on) in OFFBOARD. Read as the pilot leaving OFFBOARD,
    it ended the landing at engagement (PILOT, aborted); the landing goes on. (A switch after PX4
    said OFFBOARD is the pilot's at once: test_pilot_switching_out_of_offboard_stops_commanding.)"""
    f = fly(faults=Faults(stale_heartbeat_s=0.017))
    r = f.report
    assert r["faults"]["stale_heartbeat_s"] is not None, r["faults"]
    assert "PILOT" not in f.transitions and r["failsafes"] == [], (f.transitions, r["failsafes"])
    _landed_well(f)


def test_carrier_swerving_during_descent_aborts(fly) -> None:
    """The carrier leaves the path the plan assumed while the vehicle descends: ABORT; with no
    go-around configured the documented end is HOLD. Which of the two carrier-motion faults ends
    the descent is a race: the carrier leaving the path the plan assumed, or, where the terminal
    descent's re-aims (every 0.25 s, at the newest carrier estimate) have followed the swerve, the
    vehicle left low beside the pad (0.59 m off 0.29 m above it, seen here since the attitude lead
    follows PX4's gain and the descent keeps its pace)."""
    f = fly(faults=Faults(swerve=(0.8, 2.0)), config={"mission": {"go_around_attempts": 0}})
    r = f.report
    assert r["faults"]["swerved"] > 0 and r["faults"]["trigger_near_s"] is not None, f.transitions
    assert r["final_state"] == "holding", (f.transitions, r["events"][-12:])
    assert {"carrier_left_predicted_path", "off_pad_low"} & set(f.failsafe_faults), f.failsafe_faults
    assert f.transitions[-2:] == ["ABORT", "HOLD"]
    assert not r["truth"]["crashed"]


def test_planner_failures_abort_to_hold(fly) -> None:
    f = fly(config={"faults": {"planner_fail_after": 1}})
    r = f.report
    assert r["final_state"] == "holding", (f.transitions, r["events"][-12:])
    assert "replans_failed" in f.failsafe_faults
    assert r["replans_failed"] >= 3
    assert len(f.kinds("replan_rejected", rejection="failed")) >= 3
    assert _commanded(f, "hold")
    assert not r["truth"]["crashed"]


def test_pilot_switching_out_of_offboard_stops_commanding(fly) -> None:
    f = fly(faults=Faults(pilot_switch_s=0.5))
    r = f.report
    t_switch = r["faults"]["pilot_switch_s"]
    assert t_switch is not None
    assert r["final_state"] == "aborted", (f.transitions, r["events"][-12:])
    assert "left_offboard" in f.failsafe_faults
    # never asked for OFFBOARD again, and stopped streaming within one heartbeat + a tick
    assert len(f.kinds("command", command="offboard", accepted=True)) == 1
    assert r["faults"]["last_setpoint_s"] - t_switch < 1.3
    assert "LANDED" not in f.transitions


def test_a_flight_is_deterministic(fly) -> None:
    """Same scenario, seed and modelled compute time: the same setpoints, bit for bit."""
    a, b = fly("paper-1"), fly("paper-1", fresh=True)  # the shared nominal flight, and one more
    assert a is not b
    assert len(a.setpoints) > 100
    assert a.setpoints == b.setpoints
    assert a.report["mission"] == b.report["mission"]


@pytest.mark.parametrize("scenario", ["paper-2", "paper-3"])
def test_low_start_and_carrier_above_scenarios_end_safely_with_a_slow_planner(fly, scenario: str) -> None:
    """paper-2 / paper-3 with the planner 3x slower (the compute time a slower companion computer
    would need): landed or holding after the go-around, never a crash or a plan into the ground."""
    f = fly(scenario, compute_s=3 * COMPUTE_S, max_time_s=60.0)
    r = f.report
    assert r["final_state"] in ("landed", "holding"), (f.transitions, r["events"][-12:])
    assert not r["truth"]["crashed"], r["truth"]
    if r["final_state"] == "landed":
        _landed_well(f)
    else:
        assert set(f.failsafe_faults) <= {"replans_failed", "no_first_plan", "descent_too_fast"}
        assert _commanded(f, "hold")


def test_a_long_wait_before_offboard_does_not_wind_up_the_state_filter() -> None:
    """While PX4 flies its own HOLD (READY, 8 s here) the thrust we command does not act: the
    filter must not learn an external acceleration from it (it wound up to 0.59 m/s^2 in 20 s and
    steered the NMPC at engagement)."""
    doc = {"scenario": "paper-2", "mission": {"stream_before_offboard_s": 8.0}}
    cfg = config_from_dict(with_airframe(doc, ()))
    vf = VirtualFlight(cfg, mock_world(["--scenario", "paper-2"]), compute_s=COMPUTE_S, planner=_planner(cfg))
    vf.run(8.6)  # just past the engagement
    assert vf.core.mission.engaged
    assert float(np.linalg.norm(vf.core.filter.bias)) < 0.15, vf.core.filter.bias


@pytest.mark.parametrize("seeded", [True, False])
def test_the_filter_starts_from_the_wind_px4s_hold_was_balancing(monkeypatch, seeded: bool) -> None:
    """2 m/s of wind on SIH's drag is 2 m/s^2 that PX4's position hold leans against before the
    service engages: the state filter starts from it (what the hold's attitude and velocity say),
    so the NMPC knows the wind from its first setpoint; unseeded, the filter has learnt well under
    half of it 0.1 s after engagement."""
    import companion.guidance as guidance

    monkeypatch.setattr(guidance, "SEED_BIAS_FROM_HOLD", seeded)
    argv = ["--scenario", "paper-2", "--profile", "px4-sih", "--wind", "2", "--gust", "0"]
    cfg = config_from_dict(with_airframe({"scenario": "paper-2"}, argv))
    vf = VirtualFlight(cfg, mock_world(argv), compute_s=COMPUTE_S, planner=_planner(cfg))
    vf.run(1.4)  # engaged at ~1.3 s
    assert vf.core.mission.engaged
    seeds = [e.message for e in vf.core.events if e.kind == guidance.EventKind.ESTIMATE]
    if seeded:
        m = re.search(r"hold attitude: \(([-+][\d.]+), ([-+][\d.]+)\) m/s\^2", seeds[0]) if seeds else None
        assert len(seeds) == 1 and m is not None, seeds
        assert float(m.group(1)) == pytest.approx(2.0, abs=0.25) and abs(float(m.group(2))) < 0.25
        assert vf.core.filter.bias[0] == pytest.approx(2.0, abs=0.25), vf.core.filter.bias
    else:
        assert not seeds and vf.core.filter.bias[0] < 0.9, vf.core.filter.bias


def test_gps_grade_pad_height_refuses_the_descent_and_ends_in_hold(fly) -> None:
    """PX4 SIH's physics with GPS-grade EKFs, one per vehicle (the mock's px4-sih profile): the pad
    height through two independent estimates is known to ~0.5 m, so the service never descends
    onto it (issue 9: true touchdowns 0.36-1.16 m from the carrier); it goes around once, refuses
    again and hands the vehicle to PX4's HOLD. Nothing touches the carrier."""
    f = fly("paper-4", mock_args=("--profile", "px4-sih", "--estimator", "gps", "--seed", "3"))
    r = f.report
    assert r["final_state"] == "holding", (f.transitions, r["events"][-12:])
    assert not r["truth"]["touchdown"] and not r["truth"]["crashed"], r["truth"]
    assert set(f.failsafe_faults) == {"pad_height_unknown"}, r["failsafes"]
    refused = f.kinds("descent_refused", fault="pad_height_unknown")
    assert len(refused) == 2 and "pad height known to" in refused[0]["message"]
    assert _commanded(f, "hold") and "GO_AROUND" in f.transitions


@pytest.mark.parametrize("seed", [1, 2])
def test_px4_sih_with_vision_lands_on_the_moving_carrier_modelling_sihs_airframe(fly, seed: int) -> None:
    """PX4 SIH's physics (1 kg, 5 N rotors, 1 N/(m/s) drag, PX4's attitude loops, land detector)
    with mocap-grade estimates, the service modelling that airframe (`vehicle.airframe`): it lands
    on the circling pad, and PX4's own land detector confirms it (the disarm is not forced)."""
    f = fly(
        "paper-4",
        mock_args=("--profile", "px4-sih", "--estimator", "vision", "--seed", str(seed)),
        config={"vehicle": {"airframe": "px4-sih-quadx"}},
    )
    _landed_well(f, max_error_m=0.2, max_speed_mps=0.4)
    r = f.report
    assert r["truth"]["tracking_rmse_m"] < 0.2 and r["failsafes"] == []
    assert _commanded(f, "disarm") and not f.kinds("command", command="force_disarm")
    # each accepted replan took over from the reference a few cm from its start (the vehicle's
    # predicted state): measured per switch, at most one per accepted plan
    off = r["replan_offset_m"]
    assert 5 <= off["switches"] <= r["replans_ok"], (off, r["replans_ok"])
    assert off["p50"] <= off["p90"] < 0.15 and float(np.linalg.norm(off["mean_enu"])) <= off["p90"]


def test_the_truth_tracking_figure_does_not_charge_the_telemetry_age(fly) -> None:
    """With the mock reporting its truth as the estimate, the sim's true-position RMSE (the true
    position now against the reference now) is no larger than the core's own (the measurement
    against the reference at its stamp, which the estimate's age beyond the stamp adds to). Against
    the reference at the measurement's stamp it read 4.7 cm to the core's 4.1: the telemetry's age
    (~12 ms) times the speed, charged as tracking error."""
    f = fly(
        "paper-4",
        mock_args=("--profile", "px4-sih", "--estimator", "truth", "--seed", "1"),
        config={"vehicle": {"airframe": "px4-sih-quadx"}},
    )
    r = f.report
    assert r["landed"], r["events"][-8:]
    assert r["truth"]["tracking_rmse_m"] <= r["tracking_rmse_m"], (r["truth"], r["tracking_rmse_m"])


def test_without_the_airframe_the_dragged_vehicle_is_not_landed_well(fly) -> None:
    """The same flight, the service modelling paper-4's drag-free 0.66 kg vehicle: it lags its
    reference on the pad (what made every px4-sih landing fail before the airframe existed)."""
    f = fly(
        "paper-4",
        mock_args=("--profile", "px4-sih", "--estimator", "vision", "--seed", "1"),
        config={"vehicle": {"airframe": ""}},  # "": the scenario's own vehicle
    )
    r = f.report
    good = (
        r["final_state"] == "landed" and r["touchdown_error_m"] is not None and r["touchdown_error_m"] < 0.1
    )
    assert not good, (r["final_state"], r["touchdown_error_m"])


SIH_QUADX = "sitl_tests/px4/sih_quadx.toml"  # the genuine-PX4 suite's geometry: a carrier on the ground


def _fly_killed(fly: Callable[..., Flight], kill_s: float, hold_s: float | None = None) -> Flight:
    config: dict[str, Any] = {"vehicle": {"airframe": "px4-sih-quadx"}}
    if hold_s is not None:
        config["limits"] = {"hold_s": hold_s}
    return fly(
        SIH_QUADX,
        faults=Faults(kill_s=kill_s),
        mock_args=("--profile", "px4-sih", "--estimator", "vision", "--seed", "1"),
        config=config,
        max_time_s=30.0,
    )


@pytest.mark.parametrize("kill_s", [1.5, 2.0, 2.5, 3.0])
def test_service_killed_mid_approach_px4_holds_its_last_setpoint_and_its_failsafe_lands_it(
    fly: Callable[..., Flight], kill_s: float
) -> None:
    """SIGKILL of the companion mid-approach (as the genuine-PX4 kill case): PX4 flies the last
    setpoint for COM_OF_LOSS_T, then its RTL lands it. Every setpoint was safe to be the last one
    (the hold envelope), so the vehicle meets the ground or the pad slowly, never in a crash."""
    f = _fly_killed(fly, kill_s)
    truth, faults = f.report["truth"], f.report["faults"]
    assert faults["killed_s"] is not None and f.report["stop_reason"] == "killed; PX4 disarmed", f.report
    assert not truth["crashed"], truth
    assert truth["max_ground_impact_mps"] < 1.5, truth
    assert f.setpoints[-1].t_s <= faults["killed_s"]  # nothing left the dead process


def test_without_the_hold_envelope_the_same_kill_hits_the_ground_hard(fly: Callable[..., Flight]) -> None:
    """The control case: the same kill with the envelope off (limits.hold_s = 0) holds a low-thrust
    dive setpoint, and the vehicle hits the ground at over 3 m/s (genuine PX4: 2.6-3.3 m/s)."""
    f = _fly_killed(fly, 2.0, hold_s=0.0)
    truth = f.report["truth"]
    assert f.report["hold_floor_ticks"] == 0
    assert truth["crashed"] and truth["max_ground_impact_mps"] > 3.0, truth


def _fly_with_tracker_fault(limits: dict[str, float], fault: Callable[[Any, Any, Any], Any]) -> Flight:
    """paper-4 in virtual time with ``limits`` over the defaults and the core's own tracker's
    setpoint passed through ``fault(core, state, setpoint)`` (returns the setpoint flown)."""
    cfg_dict: dict[str, Any] = {"scenario": "paper-4"}
    if limits:
        cfg_dict["limits"] = limits
    cfg = config_from_dict(with_airframe(cfg_dict, ()))
    vf = VirtualFlight(cfg, mock_world(["--scenario", "paper-4"]), compute_s=COMPUTE_S, planner=_planner(cfg))
    core, update = vf.core, vf.core.tracker.update

    def faulty(t_s: float, state: Any, bias: Any = None) -> Any:
        return fault(core, state, update(t_s, state, bias))

    vf.core.tracker.update = faulty  # type: ignore[method-assign]
    rep = vf.run(40.0)
    _assert_setpoints_valid(vf.setpoints)
    return Flight(rep, vf.setpoints, vf.gcs)


def _fly_diving_near_the_pad(touchdown_impact_mps: float | None) -> Flight:
    """paper-4 with the tracker's thrust cut to 0.6 of its solution in the terminal descent's last
    0.25 m above the pad (injected on the core's own tracker: a starved, oscillating loop's low
    swing, as the busy-process flights measured 0.23 of full thrust against a hover of 0.49)."""

    def diving(core: Any, state: Any, sp: Any) -> Any:
        rel_p = core._rel_now[0]
        if core.terminal and rel_p is not None and float(rel_p[2]) < 0.25:
            return dataclasses.replace(sp, thrust_n=0.6 * sp.thrust_n)
        return sp

    lim = {} if touchdown_impact_mps is None else {"touchdown_impact_mps": touchdown_impact_mps}
    return _fly_with_tracker_fault(lim, diving)


def test_a_tracker_diving_at_the_pad_is_caught_by_the_touchdown_guard() -> None:
    """Issue "Never crash when compute is short": whatever the tracker commands in the last
    0.25 m, the touchdown guard (limits.touchdown_impact_mps, 0.35 m/s; on the predicted state,
    no solver) raises the thrust so the vehicle meets the pad within the bound: the mock's truth
    sees a touchdown, no crash, slower than its 0.5 m/s."""
    f = _fly_diving_near_the_pad(None)
    r, truth = f.report, f.report["truth"]
    assert r["touchdown_guard_ticks"] > 0
    assert truth["touchdown"] and not truth["crashed"], truth
    assert truth["touchdown_speed_mps"] < 0.45, truth
    assert r["final_state"] == "landed", (f.transitions, r["events"][-12:])


def test_without_the_touchdown_guard_the_same_dive_crashes_on_the_pad() -> None:
    """The control case: the guard off (touchdown_impact_mps = 0), the hold envelope alone (1 m/s
    if the stream stopped) lets the dive meet the pad too fast: the mock calls it a crash."""
    f = _fly_diving_near_the_pad(0.0)
    r, truth = f.report, f.report["truth"]
    assert r["touchdown_guard_ticks"] == 0
    assert truth["crashed"] and "touchdown too fast" in truth["crash_reason"], truth


def _fly_pushed_off_the_pad(deck_clearance_m: float | None) -> Flight:
    """paper-4 with the tracker's setpoint, in the terminal descent below 0.6 m above the pad and
    within 0.5 m of its centre (over the carrier), tilted 12 deg away from the centre (towards
    where the vehicle already is off it, east if on it) and its thrust cut to 0.85: a starved
    loop's swing off the centre and down, as the CI flight that hit the carrier 0.36 m from the
    pad centre out of the alignment gate's hover."""
    tilt = math.radians(12.0)

    def pushing(core: Any, state: Any, sp: Any) -> Any:
        rel_p = core._rel_now[0]
        near = rel_p is not None and float(rel_p[2]) < 0.6 and math.hypot(rel_p[0], rel_p[1]) < 0.5
        if core.terminal and rel_p is not None and near:
            away = np.array([float(rel_p[0]), float(rel_p[1])])
            n = float(np.linalg.norm(away))
            away = away / n if n > 0.02 else np.array([1.0, 0.0])
            z_axis = np.array([away[0] * math.sin(tilt), away[1] * math.sin(tilt), math.cos(tilt)])
            q = quat_from_z_axis(z_axis, yaw_of(state[6:10]))
            return dataclasses.replace(sp, q_enu_flu_wxyz=q, thrust_n=0.85 * sp.thrust_n)
        return sp

    lim = {} if deck_clearance_m is None else {"deck_clearance_m": deck_clearance_m}
    return _fly_with_tracker_fault(lim, pushing)


def test_a_tracker_pushing_off_the_pad_is_kept_off_the_deck_by_the_guard() -> None:
    """Issue "Never crash when compute is short": whatever the tracker commands near the pad, off
    it (over the carrier's deck) the touchdown guard keeps the vehicle limits.deck_clearance_m
    (0.1 m) above the pad plane: the mock's truth sees no crash, and the service ends safely."""
    f = _fly_pushed_off_the_pad(None)
    r, truth = f.report, f.report["truth"]
    assert r["deck_guard_ticks"] > 0
    assert not truth["crashed"], truth
    # pushed further, beside the pad and low: a go-around at once (then, pushed again, PX4 HOLD)
    off = [e for e in r["event_log"] if e["kind"] == "descent_refused" and e.get("offset_m") is not None]
    assert off and off[0]["offset_m"] > 0.4 and off[0]["fault"] == "off_pad_low", r["events"][-12:]
    assert "GO_AROUND" in f.transitions
    assert r["final_state"] in ("landed", "holding"), (f.transitions, r["events"][-12:])


def test_without_the_deck_guard_the_same_push_hits_the_carrier_off_the_pad() -> None:
    """The control case: the deck guard off (limits.deck_clearance_m = 0), the same push meets the
    carrier's deck off the pad: the mock calls it a crash."""
    f = _fly_pushed_off_the_pad(0.0)
    r, truth = f.report, f.report["truth"]
    assert r["deck_guard_ticks"] == 0
    assert truth["crashed"] and "off the pad" in truth["crash_reason"], truth
