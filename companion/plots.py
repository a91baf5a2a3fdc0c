"""Plots (matplotlib, Agg): what the paper's Figs. 4, 6 and 7 show for a plan.

matplotlib is the optional extra ``avc-lander[plot]``: the flight service never imports it, and the
commands that plot check for it first (:func:`require_matplotlib`) and say how to get it.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from planning.errors import InputError

if TYPE_CHECKING:
    from planning.planner import PlanResult
    from planning.scenario import Scenario

PLOT_EXTRA_HINT = (
    "plots need matplotlib, which is not installed: pip install 'avc-lander[plot]' "
    "(in a checkout: .venv/bin/pip install -e '.[plot]')"
)


def matplotlib_available() -> bool:
    """True when matplotlib can be imported (the ``plot`` extra is installed)."""
    try:
        import matplotlib  # noqa: F401
    except ImportError:
        return False
    return True


def require_matplotlib(option: str) -> None:
    """Raise :class:`InputError` naming ``option`` (e.g. ``--plot PLAN.png``) when matplotlib is
    missing, before any work is done."""
    if not matplotlib_available():
        raise InputError(f"{option}: {PLOT_EXTRA_HINT}")


def plot_plan(sc: Scenario, r: PlanResult, path: Path) -> None:
    """3-D path (6-DoF plan, LC guess, carrier path, landing cone at t_f, NFZ) + rotor thrusts."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    p = r.plan
    fig = plt.figure(figsize=(13, 5.5))
    ax = fig.add_subplot(1, 2, 1, projection="3d")
    pos = p.state[:, 0:3]
    dense = np.array([p.sample(t).state[0:3] for t in np.linspace(0, p.t_f_s, 200)])
    ax.plot(dense[:, 0], dense[:, 1], dense[:, 2], "b-", label="6-DoF plan (SCP)")
    ax.plot(pos[:, 0], pos[:, 1], pos[:, 2], "b.", ms=5)
    if r.lc is not None and r.lc.status == "optimal":
        lp = r.lc.position_m
        ax.plot(lp[:, 0], lp[:, 1], lp[:, 2], "g--", label="3-DoF plan (LC)")
    tt = np.linspace(0, max(p.t_f_s, 1e-3), 100)
    cp_ = np.array([sc.pad_position_m(p.t0_s + t) for t in tt])
    ax.plot(cp_[:, 0], cp_[:, 1], cp_[:, 2], "k-", lw=2, label="carrier pad")
    pf = sc.pad_position_m(p.t0_s + p.t_f_s)
    ax.scatter(*pf, c="r", s=40, label="touchdown")
    # landing cone at t_f, up to the safe height
    gam = math.radians(sc.cone_angle_deg)
    hgt = np.linspace(0, sc.safe_height_m * 1.5, 8)
    ang = np.linspace(0, 2 * math.pi, 30)
    hh, aa = np.meshgrid(hgt, ang)
    rr = hh / math.tan(gam)
    ax.plot_wireframe(
        pf[0] + rr * np.cos(aa),
        pf[1] + rr * np.sin(aa),
        pf[2] + hh,
        color="orange",
        lw=0.4,
        alpha=0.6,
    )
    for z in sc.nfz:
        c = z.center_m(p.t0_s + p.t_l_s, sc.carrier)
        u, v = np.meshgrid(np.linspace(0, 2 * math.pi, 20), np.linspace(0, math.pi, 10))
        h = np.asarray(z.h_diag)
        ax.plot_wireframe(
            c[0] + np.cos(u) * np.sin(v) / h[0],
            c[1] + np.sin(u) * np.sin(v) / h[1],
            c[2] + np.cos(v) / h[2],
            color="r",
            lw=0.3,
            alpha=0.4,
        )
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_zlabel("z (m, up)")
    ax.set_title(f"{sc.name}: {p.status}, t_l={p.t_l_s:.2f} s, t_f={p.t_f_s:.2f} s")
    ax.legend(loc="upper left", fontsize=8)

    ax2 = fig.add_subplot(1, 2, 2)
    for i in range(4):
        ax2.plot(p.t_s, p.rotor_thrust_n[:, i], ".-", label=f"T{i + 1}")
    ax2.axhline(sc.params.rotor_thrust_min_n, color="k", ls="--", lw=1, label="bounds")
    ax2.axhline(sc.params.rotor_thrust_max_n, color="k", ls="--", lw=1)
    ax2.axvline(p.t_l_s, color="gray", ls=":", lw=1, label="t_l")
    ax2.set_xlabel("t (s)")
    ax2.set_ylabel("rotor thrust (N)")
    ax2.set_title("rotor thrusts (FOH between nodes)")
    ax2.legend(fontsize=8)
    ax2.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
