"""Compile the SCP discretization (and the plans' sampling table) to C with gcc, once per vehicle.

The one module of ``planning/`` that does I/O (files, a compiler subprocess), and only when called:
the CLI and services call :func:`compile_discretization` at start-up; everything else in
``planning/`` stays pure numerics. Measured: CasADi's virtual machine takes 6-15 ms for the 19
intervals of a paper case (RK4 sensitivities), the compiled code 0.5 ms; the same library holds
the RK4 chain that builds a plan's dense sampling table (``Plan.sample``), which a warm replan
needs for the previous plan. As
``companion.closed_loop.compile_tracker`` does for the NMPC, the library lives in
``$AVC_LANDER_CACHE`` (default ``~/.cache/avc-lander``)/scp, keyed by a hash of the generated C
source; the first build takes ~35 s on a loaded 2-core machine at -O1, later runs load it. The
compiled function is checked against the symbolic one before it is used; on any failure the
planner keeps the (equivalent) interpreted function.
"""

from __future__ import annotations

import hashlib
import os
import shutil
import subprocess
import tempfile
from pathlib import Path
from typing import Any

import casadi as ca
import numpy as np

from planning.discretize import SUBSTEPS, symbolic_interval_function, use_compiled_interval
from planning.model import NU, NX, QuadrotorParams, foh_rk4_chain_function
from planning.trajectory import TABLE_SUBSTEPS, use_compiled_chain

_CHECK_RTOL = 1e-9  # same expression graph, same double arithmetic: only the evaluation order differs


def cache_root(cache_dir: str | os.PathLike[str] | None = None) -> Path:
    """``cache_dir``, else ``$AVC_LANDER_CACHE``, else ``~/.cache/avc-lander``."""
    return Path(cache_dir or os.environ.get("AVC_LANDER_CACHE", "") or Path.home() / ".cache" / "avc-lander")


def c_source(file_stem: str, functions: list[ca.Function]) -> str:
    """CasADi's C code for ``functions`` in one translation unit (``file_stem``.c), as text."""
    with tempfile.TemporaryDirectory() as tmp:
        gen = ca.CodeGenerator(f"{file_stem}.c", {"with_header": False})
        for f in functions:
            gen.add(f)
        gen.generate(tmp + os.sep)
        return (Path(tmp) / f"{file_stem}.c").read_text()


def cached_library(
    cache: Path, file_stem: str, text: str, cc: str, opt_flag: str, timeout_s: float, build: bool = True
) -> tuple[Path, bool] | None:
    """The shared library of C ``text`` in ``cache`` (keyed by a hash of the source, the flag and
    CasADi's version), built with ``cc`` unless it is there: (path, built now). None when it is not
    there and ``build`` is False. The build goes to a per-process file, then an atomic rename, so
    concurrent runs never load a half-written library. Raises OSError / SubprocessError."""
    version = str(getattr(ca, "__version__", ""))
    key = hashlib.sha256((text + opt_flag + version).encode()).hexdigest()[:16]
    lib = cache / f"{file_stem}_{key}.so"
    if lib.exists():
        return lib, False
    if not build:
        return None
    src = cache / f"{file_stem}_{key}.c"
    src.write_text(text)
    part = cache / f"{file_stem}_{key}.{os.getpid()}.so"
    subprocess.run(
        [cc, opt_flag, "-fPIC", "-shared", str(src), "-o", str(part)],
        check=True,
        capture_output=True,
        timeout=timeout_s,
    )
    part.replace(lib)
    return lib, True


def _agrees(sym: ca.Function, comp: ca.Function, params: QuadrotorParams, extra: tuple[float, ...]) -> bool:
    rng = np.random.default_rng(0)
    x = rng.normal(size=NX)
    x[6:10] /= np.linalg.norm(x[6:10])
    u0 = rng.uniform(params.rotor_thrust_min_n, params.rotor_thrust_max_n, NU)
    u1 = rng.uniform(params.rotor_thrust_min_n, params.rotor_thrust_max_n, NU)
    args = (x, u0, u1, *extra)
    n_out = sym.n_out()
    res_s: Any = sym(*args)
    res_c: Any = comp(*args)
    out_s = list(res_s) if n_out > 1 else [res_s]  # a single output comes back bare
    out_c = list(res_c) if n_out > 1 else [res_c]
    for a, b in zip(out_s, out_c, strict=True):
        a_, b_ = np.asarray(a), np.asarray(b)
        if not np.allclose(a_, b_, rtol=_CHECK_RTOL, atol=_CHECK_RTOL):
            return False
    return True


def compile_discretization(
    params: QuadrotorParams,
    *,
    substeps: int = SUBSTEPS,
    cache_dir: str | os.PathLike[str] | None = None,
    opt_flag: str = "-O1",
    build: bool = True,
) -> str:
    """Build (or load from the cache) the C twin of the discretization of ``params``, check it and
    register it for this process. Returns a one-line status (``scp discretization compiled
    (built|cached NAME)`` or why it stays interpreted). ``build=False`` only loads a cached
    library (a fraction of a second) and says ``not built yet`` otherwise."""
    cc = shutil.which("gcc") or shutil.which("cc")
    if cc is None:
        return "scp discretization interpreted (no C compiler)"
    sym = symbolic_interval_function(params, substeps)
    chain = foh_rk4_chain_function(params, TABLE_SUBSTEPS)  # the plans' sampling table, same library
    try:
        cache = cache_root(cache_dir) / "scp"
        cache.mkdir(parents=True, exist_ok=True)
        text = c_source("foh_interval", [sym, chain])
        found = cached_library(cache, "foh_interval", text, cc, opt_flag, 600, build=build)
        if found is None:
            return "scp discretization interpreted (not built yet)"
        lib, built = found
        comp = ca.external(sym.name(), str(lib))
        comp_chain = ca.external(chain.name(), str(lib))
        if not (_agrees(sym, comp, params, (2.0, 0.1)) and _agrees(chain, comp_chain, params, (0.02,))):
            return "scp discretization interpreted (compiled code disagrees with the symbolic one)"
        use_compiled_interval(params, comp, substeps)
        use_compiled_chain(params, comp_chain)
    except (OSError, subprocess.SubprocessError, RuntimeError, ValueError) as exc:
        return f"scp discretization interpreted (compile failed: {type(exc).__name__})"
    return f"scp discretization compiled ({'built' if built else 'cached'} {lib.name})"


def params_to_json(params: QuadrotorParams) -> str:
    """``params`` as JSON (for :func:`main` in another process)."""
    import dataclasses
    import json

    return json.dumps(dataclasses.asdict(params))


def main(argv: list[str] | None = None) -> int:
    """``python -m planning.codegen PARAMS_JSON``: build the cached library for a vehicle (how the
    replanner worker builds it in the background, niced, without blocking its first plans)."""
    import contextlib
    import json
    import sys

    with contextlib.suppress(OSError, AttributeError):
        os.nice(10)  # a background build: the flight comes first
    args = sys.argv[1:] if argv is None else argv
    d = json.loads(args[0])
    d["inertia_kgm2"] = tuple(d["inertia_kgm2"])
    status = compile_discretization(QuadrotorParams(**d))
    print(status)
    return 0 if "compiled" in status else 1


if __name__ == "__main__":
    raise SystemExit(main())
