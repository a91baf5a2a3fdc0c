"""Linear translational drag in the one model (``QuadrotorParams.drag_n_per_mps``) and airframe
files (``planning.scenario.load_airframe``): an analytic coast holds (both transcriptions agree
with drag in tests/planning/test_model.py),
plans made with drag are feasible for the dragged vehicle (integrated independently), and a bad
airframe file names the field."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from planning.errors import InputError
from planning.model import QuadrotorParams, dynamics_numpy, rk4_step
from planning.planner import Planner
from planning.scenario import list_airframes, load_airframe, load_scenario, with_airframe

SIH = load_airframe("px4-sih-quadx")


def test_the_shipped_sih_airframe_is_sihs_vehicle() -> None:
    assert "px4-sih-quadx" in list_airframes()
    assert SIH.mass_kg == 1.0 and SIH.rotor_thrust_max_n == 5.0 and SIH.drag_n_per_mps == 1.0
    assert SIH.inertia_kgm2 == (0.025, 0.025, 0.030)


def test_a_level_coast_at_hover_thrust_decays_exponentially() -> None:
    """Level, hover thrust, moving 2 m/s east: v(t) = v0 exp(-k t / m), x(t) = v0 m/k (1 - exp(.))."""
    p = SIH
    x = p.hover_state([0.0, 0.0, 5.0])
    x[3] = 2.0
    u = np.full(4, p.hover_rotor_thrust_n)
    dt, n = 0.01, 200
    for _ in range(n):
        x = rk4_step(x, u, u, dt, p)
    t = dt * n
    tau = p.mass_kg / p.drag_n_per_mps
    assert x[3] == pytest.approx(2.0 * math.exp(-t / tau), rel=1e-8)
    assert x[0] == pytest.approx(2.0 * tau * (1.0 - math.exp(-t / tau)), rel=1e-8)
    assert x[2] == pytest.approx(5.0, abs=1e-12) and x[5] == pytest.approx(0.0, abs=1e-12)
    # the paper's vehicle (no drag) coasts on
    free = dataclasses.replace(p, drag_n_per_mps=0.0)
    y = free.hover_state([0.0, 0.0, 5.0])
    y[3] = 2.0
    for _ in range(n):
        y = rk4_step(y, u, u, dt, free)
    assert y[3] == pytest.approx(2.0, abs=1e-12)


def test_a_plan_for_the_dragged_vehicle_is_feasible_for_it_and_not_without_drag() -> None:
    """paper-4's landing flown by SIH's airframe: the planned FOH thrusts, integrated by scipy on the
    true (dragged) dynamics, reproduce the plan's states; without drag they do not."""
    sc = with_airframe(load_scenario("paper-4"), SIH)
    r = Planner(sc).plan(sc.start_state, 0.0)
    assert r.plan.usable, r.plan.message
    p = r.plan
    t, xs, u = p.t_s, p.state, p.rotor_thrust_n

    def defect(params: QuadrotorParams) -> float:
        worst = 0.0
        for k in range(len(t) - 1):

            def f(tt: float, xx: np.ndarray, k: int = k) -> np.ndarray:
                a = (tt - t[k]) / (t[k + 1] - t[k])
                return dynamics_numpy(xx, (1 - a) * u[k] + a * u[k + 1], params)

            sol = solve_ivp(f, (t[k], t[k + 1]), xs[k], method="DOP853", rtol=1e-10, atol=1e-10)
            worst = max(worst, float(np.max(np.abs(sol.y[0:6, -1] - xs[k + 1, 0:6]))))
        return worst

    assert defect(SIH) < 2e-3
    assert defect(dataclasses.replace(SIH, drag_n_per_mps=0.0)) > 10 * defect(SIH)
    # the scenario's 3-DoF thrust bounds now fit SIH's rotors (paper-4's were 4..30 N)
    assert 4 * SIH.rotor_thrust_min_n <= sc.lc_thrust_min_n < sc.lc_thrust_max_n <= 4 * SIH.rotor_thrust_max_n


def test_airframe_files_are_checked_naming_the_field(tmp_path: Path) -> None:
    good = (
        "[vehicle]\nmass_kg = 1.2\ninertia_kgm2 = [0.02, 0.02, 0.03]\narm_length_m = 0.2\n"
        "torque_coeff_m = 0.02\nrotor_thrust_min_n = 1.0\nrotor_thrust_max_n = 6.0\n"
        "body_rate_max_radps = 1.0\ndrag_n_per_mps = 0.4\n"
    )
    f = tmp_path / "mine.toml"
    f.write_text(good)
    assert load_airframe(f).drag_n_per_mps == 0.4 and load_airframe(str(f)).mass_kg == 1.2
    f.write_text(good.replace("drag_n_per_mps = 0.4", "drag_n_per_mps = -1"))
    with pytest.raises(InputError, match=r"vehicle.drag_n_per_mps = -1: must be"):
        load_airframe(f)
    f.write_text(good + "colour = 1\n")
    with pytest.raises(InputError, match=r"vehicle.colour: unknown key"):
        load_airframe(f)
    with pytest.raises(InputError, match=r"airframe 'nope': no such file and not a shipped name"):
        load_airframe("nope")


def test_the_service_config_names_a_bad_airframe() -> None:
    from companion.config import config_from_dict, flight_scenario

    with pytest.raises(InputError, match=r"vehicle.airframe = 'nope': airframe 'nope'"):
        config_from_dict({"vehicle": {"airframe": "nope"}})
    cfg = config_from_dict({"scenario": "paper-4", "vehicle": {"airframe": "px4-sih-quadx"}})
    sc = flight_scenario(cfg)
    assert sc.params == SIH and sc.carrier == load_scenario("paper-4").carrier
    plain = flight_scenario(config_from_dict({"scenario": "paper-4"}))
    assert plain.params == load_scenario("paper-4").params
