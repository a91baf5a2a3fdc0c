"""Sampling space (validation, space-filling, seeds), case files, parquet rows, summary maths."""

from __future__ import annotations

import dataclasses
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from companion.campaign.adapter import TurningCarrier, _linked_flight_class, carrier_for, start_state_for
from companion.campaign.report import Envelope, summarize
from companion.campaign.space import load_space, sample_cases, space_from_dict
from companion.campaign.spec import RunOutcome, case_from_dict, load_case
from companion.campaign.store import read_parts, write_part
from planning.errors import InputError
from planning.scenario import load_scenario

HERE = Path(__file__).parent


def test_default_space_samples_inside_its_ranges_and_covers_them() -> None:
    space = load_space(None)
    cases = sample_cases(space, 64, seed=3)
    h = np.array([c.start_horizontal_m for c in cases])
    w = np.array([c.wind_speed_mps for c in cases])
    assert h.min() >= 1.0 and h.max() <= 6.0
    assert w.min() >= 0.0 and w.max() <= 4.0
    # space-filling: every quarter of each range holds 16 +- 4 of the 64 Sobol' points
    for v, lo, hi in ((h, 1.0, 6.0), (w, 0.0, 4.0)):
        counts = np.histogram(v, bins=4, range=(lo, hi))[0]
        assert np.all(np.abs(counts - 16) <= 4), counts
    motions = {c.carrier_motion for c in cases}
    assert motions == {"static", "straight", "circle", "turn"}
    for c in cases:
        assert (c.carrier_speed_mps == 0.0) == (c.carrier_motion == "static")
        if c.carrier_motion == "circle":
            assert 0.5 <= c.carrier_speed_mps <= 2.0 and 1.0 <= c.circle_radius_m <= 3.0
        assert -0.1 <= c.mass_error <= 0.1 and -0.2 <= c.inertia_error_y <= 0.2
        assert 1.0 <= c.compute_factor <= 4.0
        assert c.estimate in ("mocap", "gps")
    assert 0 < sum(c.dropout_s > 0 for c in cases) < 64


def test_same_seed_same_cases_and_a_longer_campaign_extends_a_shorter_one() -> None:
    space = load_space(None)
    a = sample_cases(space, 10, seed=7)
    b = sample_cases(space, 10, seed=7)
    c = sample_cases(space, 37, seed=7)
    assert a == b
    assert c[:10] == a  # case ids and parameters are stable whatever --runs is
    assert [x.case_id for x in c[:3]] == ["c00000", "c00001", "c00002"]
    d = sample_cases(space, 10, seed=8)
    assert d[0] != a[0] and d[0].seed != a[0].seed
    assert len({x.seed for x in c}) == 37  # one RNG stream per run


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("[wind]\nspeed_mps = [0, 40]", "wind.speed_mps = [0, 40]: must lie in [0, 15]"),
        ("[wind]\nspeeed_mps = 1", "wind.speeed_mps: unknown key"),
        ("[bogus]\nx = 1", "bogus: unknown key"),
        ("[vehicle]\nmass_error = [0.1, -0.1]", "vehicle.mass_error = [0.1, -0.1]: lo must be <= hi"),
        ("[start]\nheight_m = [1, 2, 3]", "start.height_m = [1, 2, 3]: a range must be [lo, hi]"),
        ("[start]\nheight_m = 'high'", "start.height_m = 'high': must be a number or a [lo, hi] range"),
        ("[run]\nmax_time_s = [5, 10]", "run.max_time_s = [5, 10]: must be a single number"),
        ("[carrier]\nmotion_weights = { boat = 1.0 }", "carrier.motion_weights.boat: unknown"),
        ("[carrier]\nmotion_weights = { static = 0.0 }", "at least one weight must be > 0"),
        ("[run]\nbase_scenario = 'paper-9'", "run.base_scenario = 'paper-9'"),
        ("[estimate.gps]\npos_noise_m = -1", "estimate.gps.pos_noise_m = -1: must lie in [0, 5]"),
        ("[wind\nspeed = 1", "malformed TOML"),
    ],
)
def test_bad_space_files_name_the_field_and_the_rule(tmp_path: Path, text: str, message: str) -> None:
    p = tmp_path / "space.toml"
    p.write_text(text)
    with pytest.raises(InputError) as err:
        load_space(p)
    assert message in str(err.value)


def test_bad_space_file_is_a_one_line_exit_2_from_the_cli(tmp_path: Path) -> None:
    p = tmp_path / "space.toml"
    p.write_text("[latency]\ncommand_ms = [0, 900]\n")
    r = subprocess.run(
        [sys.executable, "-m", "companion.cli", "campaign", "--space", str(p), "--out", str(tmp_path / "o")],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert r.returncode == 2
    assert r.stderr.strip() == (
        "avc-lander campaign: error: latency.command_ms = [0, 900]: must lie in [0, 500]"
    )
    r = subprocess.run(
        [sys.executable, "-m", "companion.cli", "campaign", "--scheduler", "tcp://nowhere"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert r.returncode == 2 and "must be local or tcp://HOST:PORT" in r.stderr


def test_case_file_round_trips_exactly(tmp_path: Path) -> None:
    case = sample_cases(load_space(None), 5, seed=1)[4]
    p = tmp_path / "c.toml"
    p.write_text(case.to_toml("a comment\nover two lines"))
    assert load_case(p) == case
    assert load_case(p).spec_hash == case.spec_hash
    with pytest.raises(InputError, match=r"case\.wind_speed_mps = 'x': must be a float"):
        case_from_dict({**dataclasses.asdict(case), "wind_speed_mps": "x"})
    with pytest.raises(InputError, match=r"case\.nonsense: unknown key"):
        case_from_dict({**dataclasses.asdict(case), "nonsense": 1})


def test_parquet_parts_round_trip(tmp_path: Path) -> None:
    cases = sample_cases(load_space(None), 3, seed=2)
    outs = [
        RunOutcome(
            cases[0].case_id,
            cases[0].spec_hash,
            "landed",
            "",
            "t=3 touchdown",
            touchdown_error_m=0.02,
            touchdown_dx_m=0.012,
            touchdown_dy_m=-0.016,
            relative_speed_mps=0.2,
            failsafes=("nmpc_fallback",),
        ),
        RunOutcome(cases[1].case_id, cases[1].spec_hash, "error", "error:ValueError", "boom", traceback="Tb"),
        RunOutcome(cases[2].case_id, cases[2].spec_hash, "crashed", "hit_ground", "", unsupported=("x", "y")),
    ]
    for c, o in zip(cases, outs, strict=True):
        write_part(tmp_path, c, o)
    back = read_parts(tmp_path)
    assert list(back) == [c.case_id for c in cases]
    for c, o in zip(cases, outs, strict=True):
        c2, o2 = back[c.case_id]
        assert c2 == c
        assert o2.outcome == o.outcome and o2.failsafes == o.failsafes and o2.unsupported == o.unsupported
        assert (o2.touchdown_error_m == o.touchdown_error_m) or (math.isnan(o2.touchdown_error_m))
    import pyarrow.parquet as pq

    table = pq.read_table(tmp_path / "runs.parquet")  # the directory reads as one table
    assert table.num_rows == 3


def test_summary_counts_rates_and_envelope() -> None:
    cases = sample_cases(load_space(None), 40, seed=5)
    pairs = []
    for i, c in enumerate(cases):
        if i % 10 == 0:
            o = RunOutcome(c.case_id, c.spec_hash, "crashed", "touchdown_too_fast", "")
        elif i % 10 == 1:
            o = RunOutcome(c.case_id, c.spec_hash, "holding", "timeout", "")
        else:
            o = RunOutcome(
                c.case_id,
                c.spec_hash,
                "landed",
                "",
                "",
                touchdown_error_m=0.01 * (i % 10),
                relative_speed_mps=0.1 + 0.01 * (i % 10),
            )
        pairs.append((c, o))
    s = summarize(pairs)
    assert (s["runs"], s["landed"], s["crashed"], s["holding"], s["aborted"], s["error"]) == (
        40,
        32,
        4,
        4,
        0,
        0,
    )
    assert s["success_rate"] == pytest.approx(0.8)
    errs = [0.01 * (i % 10) for i in range(40) if i % 10 >= 2]
    assert s["touchdown_error_m_p50"] == pytest.approx(float(np.percentile(errs, 50)))
    assert s["touchdown_error_m_p95"] == pytest.approx(float(np.percentile(errs, 95)))
    inside = [p for p in pairs if Envelope().contains(p[0])]
    assert s["envelope"]["inside"]["runs"] == len(inside)
    assert s["envelope"]["inside"]["runs"] + s["envelope"]["outside"]["runs"] == 40
    assert sum(g["runs"] for g in s["by_condition"]["carrier_motion"].values()) == 40
    assert s["failure_causes"] == {"touchdown_too_fast": 4, "timeout": 4}


def test_turning_carrier_is_continuous_and_its_derivatives_are_consistent() -> None:
    car = TurningCarrier((0.0, 0.0, 2.0), 1.5, 0.3, 1.0, math.radians(-80.0), math.radians(40.0))
    h = 1e-5
    for t in np.linspace(0.0, 5.0, 51):
        v_fd = (car.position_m(t + h) - car.position_m(t - h)) / (2 * h)
        assert np.allclose(v_fd, car.velocity_mps(t), atol=1e-6)
        assert np.linalg.norm(car.velocity_mps(t)) == pytest.approx(1.5)
    for t in (1.5, 2.5):  # inside the turn (1 s .. 3 s)
        a_fd = (car.velocity_mps(t + h) - car.velocity_mps(t - h)) / (2 * h)
        assert np.allclose(a_fd, car.acceleration_mps2(t), atol=1e-5)
        assert np.linalg.norm(a_fd) == pytest.approx(1.5 * math.radians(40.0), rel=1e-4)
    v_end = car.velocity_mps(4.0)
    assert math.atan2(v_end[1], v_end[0]) == pytest.approx(0.3 - math.radians(80.0))


@pytest.mark.parametrize("ccw", [True, False])
def test_circle_carrier_starts_at_the_pad_with_the_case_heading(ccw: bool) -> None:
    case = dataclasses.replace(
        sample_cases(load_space(None), 1, seed=0)[0],
        carrier_motion="circle",
        carrier_speed_mps=1.2,
        circle_radius_m=2.0,
        circle_ccw=ccw,
        carrier_heading_deg=30.0,
    )
    car = carrier_for(case)
    assert np.allclose(car.position_m(0.0), [0.0, 0.0, case.carrier_altitude_m])
    v = car.velocity_mps(0.0)
    assert np.allclose(v, 1.2 * np.array([math.cos(math.radians(30)), math.sin(math.radians(30)), 0.0]))
    # turning left (ccw) or right (cw): the acceleration points to that side of the heading
    a = car.acceleration_mps2(0.0)
    assert np.sign(v[0] * a[1] - v[1] * a[0]) == (1 if ccw else -1)
    sc = load_scenario(case.base_scenario)
    rel = start_state_for(case, sc.params, sc.pad_offset_m)[0:3] - (car.position_m(0.0) + sc.pad_offset_m)
    assert math.hypot(rel[0], rel[1]) == pytest.approx(case.start_horizontal_m)
    assert rel[2] == pytest.approx(case.start_height_m)


class _FakeWorld:
    touchdown = False

    class vehicle:
        true_state = np.zeros(13)

    class carrier:
        @staticmethod
        def pad_position_m(t_s: float) -> np.ndarray:
            return np.zeros(3)

        @staticmethod
        def pad_velocity_mps(t_s: float) -> np.ndarray:
            return np.zeros(3)

    t_s = 0.0


def test_the_campaigns_link_delays_telemetry_and_cuts_both_ways(monkeypatch: pytest.MonkeyPatch) -> None:
    from companion.virtual import FaultLog, Faults, VirtualFlight

    got: list[tuple[float, list[object]]] = []
    sent: list[bytes] = []
    monkeypatch.setattr(VirtualFlight, "_from_world", lambda self, outs: got.append((self.t, outs)))
    monkeypatch.setattr(VirtualFlight, "_send", lambda self, data, delay_s: sent.append(data))
    cls = _linked_flight_class()
    f = cls.__new__(cls)  # the link alone: no core, no planner
    f.world, f.faults, f.flog, f.t = _FakeWorld(), Faults(cut_vehicle=(0.2, 0.1)), FaultLog(), 0.0
    f.flog.trigger_offboard_s = 0.0
    f.telemetry_latency_s = 0.04
    for k in range(40):  # one message per 10 ms
        f.t = 0.01 * k + 0.005  # off the window's edges
        f._from_world([k])
        f._send(b"%d" % k, 0.0)
    assert [outs for _, outs in got] == [[k] for k in range(36)]  # 40 ms late, in order
    assert all(t == pytest.approx(0.01 * k + 0.045) for (t, _), k in zip(got, range(36), strict=True))
    assert len(sent) == 30 and b"20" not in sent and b"29" not in sent and b"30" in sent
    assert f.flog.dropped_vehicle == 10


def test_space_from_dict_keeps_defaults_for_missing_keys() -> None:
    s = space_from_dict({"wind": {"speed_mps": 2.0}})
    assert s.ranges["wind.speed_mps"].lo == s.ranges["wind.speed_mps"].hi == 2.0
    assert s.ranges["start.horizontal_m"].lo == 1.0 and s.ranges["start.horizontal_m"].hi == 6.0
    assert all(c.wind_speed_mps == 2.0 for c in sample_cases(s, 8, seed=0))
    cheap = load_space(HERE / "cheap_space.toml")  # weights left out of a table are 0
    assert cheap.motion_weights == {"static": 1.0, "straight": 1.0, "circle": 0.0, "turn": 0.0}
    assert {c.carrier_motion for c in sample_cases(cheap, 16, seed=0)} == {"static", "straight"}


def test_envelope_edges_find_where_the_success_stops() -> None:
    cases = sample_cases(load_space(None), 64, seed=9)
    pairs = [
        (c, RunOutcome(c.case_id, c.spec_hash, "landed", "", "", touchdown_error_m=0.01))
        if c.wind_speed_mps < 2.0
        else (c, RunOutcome(c.case_id, c.spec_hash, "crashed", "hit_ground", ""))
        for c in cases
    ]
    edges = summarize(pairs)["envelope_edges"]
    assert edges["wind_mps"] == {"good_up_to": "1-2", "first_failing": "2-3"}
    gusty = [
        (c, RunOutcome(c.case_id, c.spec_hash, "landed" if c.gust_std_mps <= 0.3 else "holding", "", ""))
        for c in cases
    ]
    assert summarize(gusty)["envelope_edges"]["gust_std_mps"] == {
        "good_up_to": "0-0.3",
        "first_failing": "0.3-0.6",
    }
    # marginal over wind, every carrier-speed bin holds some of the crashes
    assert edges["carrier_speed_mps"]["good_up_to"] is None


def test_sim_case_errors_are_one_line_exit_2(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from companion.cli import main

    assert main(["sim"]) == 2
    assert "SCENARIO: missing (or --case FILE)" in capsys.readouterr().err
    assert main(["sim", "--case", str(tmp_path / "none.toml")]) == 2
    assert "cannot read" in capsys.readouterr().err
    bad = tmp_path / "bad.toml"
    case = sample_cases(load_space(None), 1, seed=0)[0]
    bad.write_text(case.to_toml().replace('carrier_motion = "', 'carrier_motion = "boat'))
    assert main(["sim", "--case", str(bad)]) == 2
    assert "case.carrier_motion = 'boat" in capsys.readouterr().err


def test_the_shipped_envelope_space_stays_inside_the_envelope() -> None:
    space = load_space(Path("envelope"))
    cases = sample_cases(space, 64, seed=4)
    assert all(Envelope().contains(c) for c in cases)
    assert max(c.carrier_speed_nominal_mps for c in cases) > 1.3  # and fills it
    assert max(c.gust_std_mps for c in cases) > 0.25 and {c.estimate for c in cases} == {"mocap"}
    # each of the bounds is reached, and the wind over the deck up to its own bound
    assert max(c.wind_speed_mps for c in cases) > 2.7
    assert 2.7 < max(c.airspeed_over_pad_mps for c in cases) <= 3.0
    assert load_space(Path("default")).ranges == load_space(None).ranges


def test_a_wind_over_the_deck_bound_skips_points_and_keeps_the_rest_of_the_sequence() -> None:
    """The bound is a filter on one Sobol' sequence: the kept cases are exactly the unbounded
    space's cases within it, in order, with their ids and seeds (gaps where points were skipped);
    a bound that keeps almost nothing is an error naming the field, not a long wait."""
    free = space_from_dict({"wind": {"max_airspeed_over_pad_mps": 50.0}})
    bounded = space_from_dict({"wind": {"max_airspeed_over_pad_mps": 2.0}})
    every = sample_cases(free, 256, seed=3)
    kept = sample_cases(bounded, 40, seed=3)
    assert all(c.airspeed_over_pad_mps <= 2.0 for c in kept)
    assert kept == [c for c in every if c.airspeed_over_pad_mps <= 2.0][:40]
    assert len({c.case_id for c in kept}) == 40 and kept[-1].index > 39  # ids are Sobol' positions
    assert sample_cases(load_space(None), 50, seed=3) == every[:50]  # the default bounds nothing
    with pytest.raises(InputError, match=r"wind\.max_airspeed_over_pad_mps = 0\.1: only \d+ of"):
        sample_cases(space_from_dict({"wind": {"max_airspeed_over_pad_mps": 0.1}}), 20, seed=3)
    with pytest.raises(InputError, match=r"wind\.max_airspeed_over_pad_mps = \[1, 2\]: must be a single"):
        space_from_dict({"wind": {"max_airspeed_over_pad_mps": [1, 2]}})


def test_the_envelope_leaves_out_gusty_and_gps_runs_and_says_so() -> None:
    """Gusts above 0.3 m/s std (where the crashes were) and GPS-grade estimates (a hold by design)
    are outside the documented envelope, whatever the issue's four bounds say; the summary's
    definition names both."""
    c = sample_cases(load_space(Path("envelope")), 1, seed=4)[0]
    env = Envelope()
    assert env.contains(dataclasses.replace(c, gust_std_mps=0.3))
    assert not env.contains(dataclasses.replace(c, gust_std_mps=0.31))
    assert not env.contains(dataclasses.replace(c, estimate="gps"))
    # a 1.5 m/s carrier straight into 3 m/s of wind: 4.5 m/s over the deck, outside
    head = dataclasses.replace(c, carrier_motion="straight", carrier_speed_mps=1.5, carrier_heading_deg=0.0)
    head = dataclasses.replace(head, wind_speed_mps=3.0, wind_direction_deg=180.0, gust_std_mps=0.0)
    assert not env.contains(head)
    assert env.contains(dataclasses.replace(head, wind_speed_mps=1.5))
    s = summarize([(c, RunOutcome(c.case_id, c.spec_hash, "landed", "", "", touchdown_error_m=0.01))])
    assert s["envelope"]["definition"]["gust_std_mps_max"] == 0.3
    assert s["envelope"]["definition"]["estimate"] == "mocap" and s["envelope"]["inside"]["runs"] == 1
    assert s["envelope"]["definition"]["airspeed_over_pad_mps_max"] == 3.0
    from companion.campaign.report import report_md

    text = report_md(s, [(c, RunOutcome(c.case_id, c.spec_hash, "landed", "", ""))], {}, [])
    assert "mocap estimates, wind over the deck <= 3.0 m/s): 1 runs" in text


def test_airspeed_over_the_pad_is_the_worst_over_the_carriers_motion() -> None:
    """|carrier velocity - wind|: a headwind adds, a tailwind subtracts; a circle meets every
    heading (speed + wind); a turn is judged on both headings; static is the wind alone."""
    c = sample_cases(load_space(None), 1, seed=0)[0]
    base = dataclasses.replace(c, carrier_speed_mps=1.5, wind_speed_mps=3.0, carrier_heading_deg=0.0)
    head = dataclasses.replace(base, carrier_motion="straight", wind_direction_deg=180.0)
    tail = dataclasses.replace(base, carrier_motion="straight", wind_direction_deg=0.0)
    assert head.airspeed_over_pad_mps == pytest.approx(4.5)
    assert tail.airspeed_over_pad_mps == pytest.approx(1.5)
    assert dataclasses.replace(tail, carrier_motion="circle").airspeed_over_pad_mps == pytest.approx(4.5)
    assert dataclasses.replace(tail, carrier_motion="static").airspeed_over_pad_mps == pytest.approx(3.0)
    turned = dataclasses.replace(tail, carrier_motion="turn", turn_angle_deg=180.0)
    assert turned.airspeed_over_pad_mps == pytest.approx(4.5)
    s = summarize([(head, RunOutcome(c.case_id, c.spec_hash, "landed", "", ""))])
    assert s["by_condition"]["airspeed_over_pad_mps"] == {"4-6": s["by_condition"]["wind_mps"]["2-3"]}
