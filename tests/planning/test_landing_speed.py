"""The optional bound on the speed relative to the carrier inside the landing cone
(``limits.max_landing_speed_mps``): it holds on the plan's cone nodes, the plan stays dynamically
feasible, and the scenario file validates it like every other field."""

from __future__ import annotations

import dataclasses
import tomllib
from importlib import resources

import numpy as np
import pytest

from planning.errors import InputError
from planning.planner import Planner
from planning.scenario import load_scenario, scenario_from_dict


def test_bound_holds_on_the_cone_nodes_of_the_moving_carrier_case() -> None:
    sc = dataclasses.replace(load_scenario("paper-4"), max_landing_speed_mps=1.2)
    r = Planner(sc).plan(sc.start_state, 0.0)
    assert r.plan.status == "converged", r.plan.message
    p = r.plan
    rel = np.array([p.state[i, 3:6] - sc.carrier.velocity_mps(p.t_s[i]) for i in range(len(p.t_s))])
    speed = np.linalg.norm(rel, axis=1)[max(sc.l_node - 1, 2) : sc.n_nodes - 1]
    # the carrier velocity is taken at the reference's node times: converged, they agree to ~1e-3
    assert speed.max() <= 1.2 + 1e-2, speed
    unbounded = Planner(load_scenario("paper-4")).plan(sc.start_state, 0.0).plan
    rel_u = np.array([unbounded.state[i, 3:6] - sc.carrier.velocity_mps(unbounded.t_s[i]) for i in range(20)])
    assert np.linalg.norm(rel_u, axis=1)[sc.l_node - 1 : 19].max() > 1.2  # the bound is active


def test_scenario_field_is_validated() -> None:
    data = tomllib.loads((resources.files("planning") / "scenarios" / "paper-1.toml").read_text())
    assert scenario_from_dict(data).max_landing_speed_mps is None
    with pytest.raises(InputError, match=r"limits.max_landing_speed_mps = -1: must be"):
        scenario_from_dict({**data, "limits": {"max_landing_speed_mps": -1}})
    assert scenario_from_dict({**data, "limits": {"max_landing_speed_mps": 2}}).max_landing_speed_mps == 2.0
