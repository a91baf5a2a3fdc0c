"""The compiled discretization and sampling table (planning.codegen) against CasADi's VM."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

import planning.discretize as disc
import planning.trajectory as traj
from planning.codegen import compile_discretization
from planning.planner import Planner
from planning.scenario import load_scenario
from planning.scp import init_from_lc


@pytest.mark.slow
def test_compiled_functions_give_the_interpreted_results(tmp_path: Path) -> None:
    sc = load_scenario("paper-2")
    planner = Planner(sc)
    first = planner.plan(sc.start_state, 0.0)
    assert first.lc is not None
    ref = init_from_lc(first.lc, sc)
    n, l = sc.n_nodes, sc.l_node
    phase = np.array([ref.t_l_s] * (l - 1) + [ref.t_f_s - ref.t_l_s] * (n - l))
    share = np.array([1.0 / (l - 1)] * (l - 1) + [1.0 / (n - l)] * (n - l))
    before = disc.discretize(sc.params, ref.x, ref.u, phase, share)
    plan = dataclasses.replace(first.plan, _dense_t=None, _dense_x=None)
    table_before = plan.sample_many(np.linspace(0.0, plan.t_f_s, 57))[0]

    # only loading what is cached: nothing is, nothing is registered
    none = compile_discretization(sc.params, cache_dir=tmp_path, build=False)
    assert none == "scp discretization interpreted (not built yet)"
    assert (sc.params, disc.SUBSTEPS) not in disc._COMPILED
    status = compile_discretization(sc.params, cache_dir=tmp_path)
    try:
        assert status.startswith("scp discretization compiled (built"), status
        assert (sc.params, disc.SUBSTEPS) in disc._COMPILED and (sc.params, 8) in traj._COMPILED_CHAIN
        assert list((tmp_path / "scp").glob("foh_interval_*.so"))
        after = disc.discretize(sc.params, ref.x, ref.u, phase, share)
        for name in ("a", "b_minus", "b_plus", "s", "c", "x_next"):
            np.testing.assert_allclose(getattr(after, name), getattr(before, name), rtol=1e-12, atol=1e-12)
        plan2 = dataclasses.replace(first.plan, _dense_t=None, _dense_x=None)
        table_after = plan2.sample_many(np.linspace(0.0, plan.t_f_s, 57))[0]
        np.testing.assert_allclose(table_after, table_before, rtol=1e-12, atol=1e-12)
        # a second call loads the library instead of building it
        assert compile_discretization(sc.params, cache_dir=tmp_path).startswith(
            "scp discretization compiled (cached"
        )
        r = planner.plan(sc.start_state, 0.0)
        assert r.plan.status == "converged" and r.scp.iterations == first.scp.iterations
    finally:
        disc._COMPILED.clear()
        disc.interval_function.cache_clear()
        traj._COMPILED_CHAIN.clear()


def test_no_compiler_keeps_the_interpreted_function(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    monkeypatch.setattr("shutil.which", lambda name: None)
    sc = load_scenario("paper-1")
    assert (
        compile_discretization(sc.params, cache_dir=tmp_path)
        == "scp discretization interpreted (no C compiler)"
    )
    assert (sc.params, disc.SUBSTEPS) not in disc._COMPILED


@pytest.mark.slow
def test_the_worker_builds_in_the_background_and_loads_it_when_built(
    monkeypatch: pytest.MonkeyPatch, tmp_path: Path
) -> None:
    """The replanner worker's start: nothing cached -> interpreted now, a niced gcc build in another
    process; once it has finished, loading the cached library takes a fraction of a second."""
    import time

    from companion.replanner import _compiled_discretization

    monkeypatch.setenv("AVC_LANDER_CACHE", str(tmp_path))
    p = dataclasses.replace(load_scenario("paper-3").params, drag_n_per_mps=0.5)  # a vehicle of its own
    try:
        status, proc = _compiled_discretization(p)
        assert status == "scp discretization interpreted (building it in the background)"
        assert proc is not None and (p, disc.SUBSTEPS) not in disc._COMPILED
        assert proc.wait(timeout=300) == 0
        t0 = time.perf_counter()
        status2, proc2 = _compiled_discretization(p)
        assert proc2 is None and status2.startswith("scp discretization compiled (cached"), status2
        assert time.perf_counter() - t0 < 5.0 and (p, disc.SUBSTEPS) in disc._COMPILED
    finally:
        disc._COMPILED.clear()
        disc.interval_function.cache_clear()
        traj._COMPILED_CHAIN.clear()
