"""Service config: defaults fly the mock, TOML round trip, errors name field, value and rule."""

from __future__ import annotations

from pathlib import Path

import pytest

from companion.config import ServiceConfig, config_from_dict, load_config
from planning.errors import InputError


def test_defaults_match_the_mock_and_the_issue() -> None:
    c = load_config(None)
    assert c == ServiceConfig()
    assert c.scenario == "paper-4"
    assert (c.vehicle.system_id, c.carrier.system_id) == (1, 2)
    assert c.timeouts.vehicle_s == 0.3 and c.timeouts.carrier_s == 0.5
    assert c.timeouts.max_replan_failures == 3
    assert c.rates.control_hz >= 50 and c.rates.replan_hz >= 5


def test_toml_file_is_read(tmp_path: Path) -> None:
    p = tmp_path / "svc.toml"
    p.write_text(
        'scenario = "paper-1"\n[rates]\nreplan_hz = 5\n[timeouts]\nvehicle_s = 0.25\n'
        '[carrier]\nsystem_id = 7\nframe = "global"\n[signing]\nkey_file = "k.key"\n'
    )
    c = load_config(p)
    assert c.scenario == "paper-1"
    assert c.rates.replan_hz == 5.0 and isinstance(c.rates.replan_hz, float)
    assert c.timeouts.vehicle_s == 0.25
    assert c.carrier.system_id == 7 and c.carrier.frame == "global"
    assert c.signing.key_file == "k.key"
    assert c.rates.control_hz == ServiceConfig().rates.control_hz  # untouched keys keep defaults


@pytest.mark.parametrize(
    ("doc", "needle"),
    [
        ({"timeouts": {"vehicle_s": -1}}, "timeouts.vehicle_s = -1.0: must be > 0"),
        ({"rates": {"control_hz": 5}}, "rates.control_hz = 5.0: must be in [20, 500]"),
        ({"vehicle": {"hover_thrust": 1.5}}, "vehicle.hover_thrust = 1.5"),
        ({"vehicle": {"attitude_p_gain": 0.0}}, "vehicle.attitude_p_gain = 0.0: must be in [1, 12]"),
        ({"carrier": {"pos_std_m": 0.0}}, "carrier.pos_std_m = 0.0: must be in (0, 10]"),
        ({"carrier": {"vel_std_mps": 11.0}}, "carrier.vel_std_mps = 11.0: must be in (0, 10]"),
        ({"vehicle": {"system_id": "one"}}, "vehicle.system_id = 'one': must be an integer"),
        ({"carrier": {"frame": "ecef"}}, 'carrier.frame = \'ecef\': must be "auto", "local" or "global"'),
        ({"rates": {"replan_hz": float("nan")}}, "rates.replan_hz = nan: must be finite"),
        ({"mission": {"bogus": 1}}, "mission.bogus: unknown key"),
        ({"nonsense": {}}, "nonsense: unknown key"),
        ({"carrier": {"system_id": 1}}, "carrier.system_id = 1: must differ from vehicle.system_id"),
        ({"vehicle": {"estimate_hover_thrust": 1}}, "must be true or false"),
        ({"rates": []}, "[rates] must be a table"),
        (
            {"mission": {"rehearsal_clearance_m": 0.1}},
            "mission.rehearsal_clearance_m = 0.1: must be 0 (off: a real touchdown) or in [0.3, 1.0]",
        ),
        ({"mission": {"rehearsal_hold_s": 0.5}}, "mission.rehearsal_hold_s = 0.5: must be in [1, 120]"),
        (
            {"mission": {"rehearsal_clearance_m": 0.5, "terminal_height_m": 0.7}},
            "mission.rehearsal_clearance_m = 0.5: must be at least 0.3 m below mission.terminal_height_m",
        ),
    ],
)
def test_bad_values_name_field_value_rule(doc: dict, needle: str) -> None:
    with pytest.raises(InputError) as ei:
        config_from_dict(doc)
    assert needle in str(ei.value)


def test_missing_and_broken_files(tmp_path: Path) -> None:
    with pytest.raises(InputError, match="does not exist"):
        load_config(tmp_path / "nope.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("[rates\ncontrol_hz = 50\n")
    with pytest.raises(InputError, match="not valid TOML"):
        load_config(bad)
