"""What a campaign gives a reviewer: ``summary.json``, three plots, ``report.md`` and a case file
for every run that did not land (``cases/<id>.toml``, replayed by ``avc-lander sim --case``).

Pure functions of the stored runs (no Dask, no simulation): the figures can be recomputed from
``runs.parquet`` alone. Success = landed; error runs count as runs that did not land.
"""

from __future__ import annotations

import itertools
import json
import math
from collections import Counter
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from companion.campaign.spec import OUTCOMES, CaseSpec, RunOutcome

Pair = tuple[CaseSpec, RunOutcome]


@dataclass(frozen=True)
class Envelope:
    """The documented envelope (issue 14's "done when"): inside it, no crash and >= 98 % landed.

    The issue's four bounds (carrier speed, mean wind, latency, compute factor) and two found
    since: gusts (Ornstein-Uhlenbeck std per axis; 200 runs of the envelope with gusts to 0.6 m/s,
    2026-12-24: 0 crashed of 100 at 0.3 or less, 5 of 100 above, each a gust in the last 0.1 m
    that the external-acceleration estimate lagged: a slide across the pad at 0.42-0.60 m/s or a
    sink the loop did not brake), the estimate (GPS-grade: the service refuses the terminal
    descent by design, a hold) and the wind over the deck (:attr:`CaseSpec.airspeed_over_pad_mps`:
    200 runs of the envelope without it, 2026-12-24: 165 of 166 landed at 3.0 m/s or less, 22 of 34
    above, none crashed; the issue's corner, a 1.5 m/s carrier into 3 m/s of wind, is 4.5 m/s over
    the deck, 25 deg of tilt on SIH's drag, beyond the mock's legs)."""

    carrier_speed_mps: float = 1.5
    wind_mps: float = 3.0
    latency_ms: float = 40.0  # command and telemetry each
    compute_factor: float = 2.0
    gust_std_mps: float = 0.3
    estimate: str = "mocap"
    airspeed_over_pad_mps: float = 3.0

    def contains(self, c: CaseSpec) -> bool:
        return (
            c.carrier_speed_nominal_mps <= self.carrier_speed_mps
            and c.wind_speed_mps <= self.wind_mps
            and max(c.command_latency_ms, c.telemetry_latency_ms) <= self.latency_ms
            and c.compute_factor <= self.compute_factor
            and c.gust_std_mps <= self.gust_std_mps
            and c.estimate == self.estimate
            and c.airspeed_over_pad_mps <= self.airspeed_over_pad_mps
        )

    def definition(self) -> dict[str, Any]:
        return {
            "carrier_speed_mps_max": self.carrier_speed_mps,
            "wind_mps_max": self.wind_mps,
            "latency_ms_max": self.latency_ms,
            "compute_factor_max": self.compute_factor,
            "gust_std_mps_max": self.gust_std_mps,
            "estimate": self.estimate,
            "airspeed_over_pad_mps_max": self.airspeed_over_pad_mps,
        }


def _latency(c: CaseSpec) -> float:
    return max(c.command_latency_ms, c.telemetry_latency_ms)


# condition name -> (value of a case, bin edges or None for categories)
CONDITIONS: dict[str, tuple[Callable[[CaseSpec], Any], tuple[float, ...] | None]] = {
    "carrier_motion": (lambda c: c.carrier_motion, None),
    "carrier_speed_mps": (lambda c: c.carrier_speed_nominal_mps, (0.0, 0.5, 1.0, 1.5, 2.0)),
    "wind_mps": (lambda c: c.wind_speed_mps, (0.0, 1.0, 2.0, 3.0, 4.0)),
    # the gusts around the mean wind (Ornstein-Uhlenbeck std per axis): the edge found so far
    "gust_std_mps": (lambda c: c.gust_std_mps, (0.0, 0.3, 0.6, 1.0)),
    "airspeed_over_pad_mps": (lambda c: c.airspeed_over_pad_mps, (0.0, 1.0, 2.0, 3.0, 4.0, 6.0)),
    "latency_ms": (_latency, (0.0, 20.0, 40.0, 60.0)),
    "compute_factor": (lambda c: c.compute_factor, (1.0, 2.0, 3.0, 4.0)),
    "estimate": (lambda c: c.estimate, None),
    "start_horizontal_m": (lambda c: c.start_horizontal_m, (1.0, 2.0, 4.0, 6.0)),
    "dropout": (
        lambda c: "none" if c.dropout_s == 0 else ("<=0.3s" if c.dropout_s <= 0.3 else ">0.3s"),
        None,
    ),
}


def _bin_label(v: float, edges: tuple[float, ...]) -> str:
    for lo, hi in itertools.pairwise(edges):
        if v <= hi:
            return f"{lo:g}-{hi:g}"
    return f">{edges[-1]:g}"


def _counts(pairs: Sequence[Pair]) -> dict[str, Any]:
    n = len(pairs)
    c: Counter[str] = Counter(o.outcome for _, o in pairs)
    d: dict[str, Any] = {"runs": n}
    d.update({k: c.get(k, 0) for k in OUTCOMES})
    d["success_rate"] = c.get("landed", 0) / n if n else None
    return d


def _pct(vals: list[float], q: float) -> float | None:
    v = [x for x in vals if math.isfinite(x)]
    return float(np.percentile(v, q)) if v else None


def by_condition(pairs: Sequence[Pair]) -> dict[str, dict[str, dict[str, Any]]]:
    out: dict[str, dict[str, dict[str, Any]]] = {}
    for name, (fn, edges) in CONDITIONS.items():
        groups: dict[str, list[Pair]] = {}
        for p in pairs:
            v = fn(p[0])
            key = str(v) if edges is None else _bin_label(float(v), edges)
            groups.setdefault(key, []).append(p)
        out[name] = {k: _counts(g) for k, g in sorted(groups.items())}
    return out


def envelope_edges(by_cond: dict[str, dict[str, dict[str, Any]]]) -> dict[str, dict[str, str | None]]:
    """Per binned condition, marginal over the others: the last bin (ascending) up to which every
    bin landed >= 98 % with no crash, and the first bin that did not."""
    out: dict[str, dict[str, str | None]] = {}
    for name, (_, edges) in CONDITIONS.items():
        if edges is None:
            continue
        groups = by_cond[name]
        labels = [lab for lab in (_bin_label(0.5 * (a + b), edges) for a, b in itertools.pairwise(edges))]
        labels += [k for k in groups if k not in labels]  # values beyond the last edge
        good: str | None = None
        bad: str | None = None
        for lab in labels:
            g = groups.get(lab)
            if g is None or not g["runs"]:
                continue
            if g["crashed"] == 0 and g["success_rate"] >= 0.98:
                good = lab
            else:
                bad = lab
                break
        out[name] = {"good_up_to": good, "first_failing": bad}
    return out


def summarize(pairs: Sequence[Pair], envelope: Envelope | None = None) -> dict[str, Any]:
    """``summary.json``: counts, success rate, touchdown precision, by condition, the envelope."""
    env = envelope or Envelope()
    landed = [o for _, o in pairs if o.outcome == "landed"]
    d = _counts(pairs)
    d["touchdown_error_m_p50"] = _pct([o.touchdown_error_m for o in landed], 50)
    d["touchdown_error_m_p95"] = _pct([o.touchdown_error_m for o in landed], 95)
    d["relative_speed_mps_p95"] = _pct([o.relative_speed_mps for o in landed], 95)
    d["tracking_rmse_m_p95"] = _pct([o.tracking_rmse_m for o in landed], 95)
    d["max_tilt_deg_p95"] = _pct([o.max_tilt_deg for _, o in pairs], 95)
    d["failure_causes"] = dict(Counter(o.cause for _, o in pairs if o.outcome != "landed").most_common())
    inside = [p for p in pairs if env.contains(p[0])]
    d["envelope"] = {
        "definition": env.definition(),
        "inside": _counts(inside),
        "outside": _counts([p for p in pairs if not env.contains(p[0])]),
    }
    d["by_condition"] = by_condition(pairs)
    d["envelope_edges"] = envelope_edges(d["by_condition"])
    d["compute"] = {
        "wall_s_p50": _pct([o.wall_s for _, o in pairs], 50),
        "nmpc_ms_p99_p50": _pct([o.nmpc_ms_p99 for _, o in pairs], 50),
        "replan_ms_p50_p50": _pct([o.replan_ms_p50 for _, o in pairs], 50),
        "nmpc_fallbacks": int(sum(o.nmpc_fallbacks for _, o in pairs)),
    }
    d["unsupported_runs"] = sum(1 for _, o in pairs if o.unsupported)
    return d


def _plots(pairs: Sequence[Pair], out_dir: Path) -> list[str]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = []
    # 1. success rate over carrier speed x wind
    se, we = (0.0, 0.5, 1.0, 1.5, 2.0), (0.0, 1.0, 2.0, 3.0, 4.0)
    n = np.zeros((len(we) - 1, len(se) - 1))
    k = np.zeros_like(n)
    for c, o in pairs:
        i = min(int(np.searchsorted(we, c.wind_speed_mps, side="right")) - 1, len(we) - 2)
        j = min(int(np.searchsorted(se, c.carrier_speed_nominal_mps, side="right")) - 1, len(se) - 2)
        n[max(i, 0), max(j, 0)] += 1
        k[max(i, 0), max(j, 0)] += o.outcome == "landed"
    rate = np.where(n > 0, k / np.maximum(n, 1), np.nan)
    fig, ax = plt.subplots(figsize=(6.5, 5))
    im = ax.imshow(
        rate,
        origin="lower",
        cmap="RdYlGn",
        vmin=0,
        vmax=1,
        aspect="auto",
        extent=(se[0], se[-1], we[0], we[-1]),
    )
    for i in range(n.shape[0]):
        for j in range(n.shape[1]):
            if n[i, j]:
                ax.text(
                    (se[j] + se[j + 1]) / 2,
                    (we[i] + we[i + 1]) / 2,
                    f"{int(k[i, j])}/{int(n[i, j])}",
                    ha="center",
                    va="center",
                    fontsize=9,
                )
    ax.set_xlabel("carrier speed (m/s)")
    ax.set_ylabel("mean wind (m/s)")
    ax.set_title("landed / runs")
    fig.colorbar(im, ax=ax, label="success rate")
    fig.tight_layout()
    fig.savefig(out_dir / "success_speed_wind.png", dpi=100)
    plt.close(fig)
    names.append("success_speed_wind.png")
    # 2. touchdown dispersion on the pad
    fig, ax = plt.subplots(figsize=(5.5, 5.5))
    ax.add_patch(plt.Circle((0, 0), 25.0, fill=False, color="k", lw=1, label="pad (25 cm)"))
    for outcome, colour in (("landed", "tab:green"), ("crashed", "tab:red")):
        pts = [
            (o.touchdown_dx_m, o.touchdown_dy_m)
            for _, o in pairs
            if o.outcome == outcome and math.isfinite(o.touchdown_dx_m)
        ]
        if pts:
            a = 100 * np.asarray(pts)
            ax.scatter(a[:, 0], a[:, 1], s=12, color=colour, label=f"{outcome} ({len(pts)})")
    ax.set_aspect("equal")
    far = [abs(v) for _, o in pairs for v in (o.touchdown_dx_m, o.touchdown_dy_m) if math.isfinite(v)]
    lim = max(40.0, 110.0 * max(far, default=0.0))  # cm: every contact point in view
    ax.set_xlim(-lim, lim)
    ax.set_ylim(-lim, lim)
    ax.set_xlabel("east of the pad centre (cm)")
    ax.set_ylabel("north of the pad centre (cm)")
    ax.set_title("touchdown points (at contact)")
    ax.legend(fontsize=8, loc="upper right")
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(out_dir / "touchdown_dispersion.png", dpi=100)
    plt.close(fig)
    names.append("touchdown_dispersion.png")
    # 3. failure modes by cause
    causes = Counter(f"{o.outcome}: {o.cause}" for _, o in pairs if o.outcome != "landed")
    fig, ax = plt.subplots(figsize=(7, 0.6 + 0.4 * max(len(causes), 1)))
    if causes:
        labels, counts = zip(*causes.most_common(), strict=True)
        ax.barh(range(len(labels)), counts, color="tab:red")
        ax.set_yticks(range(len(labels)), labels)
        ax.invert_yaxis()
    else:
        ax.text(0.5, 0.5, "no failures", ha="center", va="center", transform=ax.transAxes)
        ax.set_yticks([])
    ax.set_xlabel("runs")
    ax.set_title(f"failure modes ({sum(causes.values())} of {len(pairs)} runs)")
    fig.tight_layout()
    fig.savefig(out_dir / "failure_modes.png", dpi=100)
    plt.close(fig)
    names.append("failure_modes.png")
    return names


def _f(v: Any, scale: float = 1.0, nd: int = 1, unit: str = "") -> str:
    return "n/a" if v is None or not math.isfinite(v) else f"{v * scale:.{nd}f}{unit}"


def _rate(d: dict[str, Any]) -> str:
    return "n/a" if d["success_rate"] is None else f"{100 * d['success_rate']:.1f} %"


def report_md(summary: dict[str, Any], pairs: Sequence[Pair], meta: dict[str, Any], plots: list[str]) -> str:
    s = summary
    env = s["envelope"]
    lines = [
        f"# Campaign report: {s['runs']} landings",
        "",
        f"Command: `{meta.get('command', '')}`  ",
        f"Space: {meta.get('space', '')}; seed {meta.get('seed')}; profile {meta.get('profile')};"
        f" scheduler {meta.get('scheduler')} ({meta.get('workers')} workers);"
        f" wall {meta.get('wall_s', 0):.0f} s"
        f" for {meta.get('executed', 0)} runs executed now.",
        "",
        "## Verdict",
        "",
        f"- **Success rate {_rate(s)}** ({s['landed']} landed, {s['holding']} holding,"
        f" {s['aborted']} aborted,"
        f" **{s['crashed']} crashed**, {s['error']} errors).",
        f"- Inside the envelope (carrier <= {env['definition']['carrier_speed_mps_max']} m/s, wind <="
        f" {env['definition']['wind_mps_max']} m/s, latency <= {env['definition']['latency_ms_max']} ms,"
        f" compute factor <= {env['definition']['compute_factor_max']}, gust std <="
        f" {env['definition']['gust_std_mps_max']} m/s, {env['definition']['estimate']} estimates,"
        f" wind over the deck <= {env['definition']['airspeed_over_pad_mps_max']} m/s):"
        f" {env['inside']['runs']} runs,"
        f" success {_rate(env['inside'])}, crashed {env['inside']['crashed']}"
        " (goal: 0 crashed, >= 98 % landed).",
        f"- Outside it: {env['outside']['runs']} runs, success {_rate(env['outside'])},"
        f" crashed {env['outside']['crashed']}.",
        f"- Touchdown error p50 {_f(s['touchdown_error_m_p50'], 100, 1, ' cm')},"
        f" p95 {_f(s['touchdown_error_m_p95'], 100, 1, ' cm')}; relative speed p95"
        f" {_f(s['relative_speed_mps_p95'], 1, 2, ' m/s')} (landed runs).",
        "",
        "## Success rate by condition (where the envelope's edges are)",
        "",
    ]
    for name, groups in s["by_condition"].items():
        lines.append(
            f"**{name}**: "
            + "; ".join(f"{k}: {_rate(g)} of {g['runs']} (crashed {g['crashed']})" for k, g in groups.items())
        )
        lines.append("")
    lines += [
        "Edges (marginal over the other parameters: the last bin up to which every bin landed"
        " >= 98 % with no crash, and the first that did not):",
        "",
    ]
    for name, e in s["envelope_edges"].items():
        lines.append(
            f"- {name}: good up to {e['good_up_to'] or 'none'}; first failing {e['first_failing'] or 'none'}"
        )
    lines += ["", "## Plots", ""]
    lines += [f"![{p}]({p})" for p in plots]
    lines += ["", "## Runs that did not land", ""]
    failed = [(c, o) for c, o in pairs if o.outcome != "landed"]
    if not failed:
        lines.append("None.")
    else:
        lines.append(
            "| case | outcome | cause | carrier | speed m/s | wind m/s | gust std m/s | latency ms "
            "| compute x | detail |"
        )
        lines.append("|---|---|---|---|---|---|---|---|---|---|")
        for c, o in failed:
            lines.append(
                f"| [{c.case_id}](cases/{c.case_id}.toml) | {o.outcome} | {o.cause} | {c.carrier_motion} |"
                f" {c.carrier_speed_nominal_mps:.2f} | {c.wind_speed_mps:.2f} | {c.gust_std_mps:.2f} |"
                f" {_latency(c):.0f} |"
                f" {c.compute_factor:.2f} | {o.detail.replace('|', '/')} |"
            )
        lines += ["", "Replay one: `avc-lander sim --case DIR/cases/<id>.toml`."]
    unsup = [(c, o) for c, o in pairs if o.unsupported]
    lines += ["", "## What the simulation could not express", ""]
    if unsup:
        lines.append(f"{len(unsup)} runs had parameters the mock's world cannot express:")
        for c, o in unsup[:20]:
            lines.append(f"- {c.case_id}: " + "; ".join(o.unsupported))
    else:
        lines.append("Nothing: every sampled parameter was simulated.")
    lines += [
        "",
        "Model (see `companion/campaign/adapter.py`): the service's guidance core (mission state"
        " machine, watchdogs, planner, NMPC, terminal descent) against the mock's world in virtual time"
        " (`companion.virtual.VirtualFlight`, as `avc-lander sim`); planner compute time modelled"
        " (`compute_factor x replan_base_ms`), not measured. `holding` / `aborted`: the service's final"
        " state (cause `hold:<failsafe>` / `abort:<failsafe>`), or `timeout` when it had none by"
        " `max_time_s`; `landed` / `crashed`: the mock's own contact model.",
        "",
    ]
    return "\n".join(lines)


def write_outputs(out_dir: Path, pairs: Sequence[Pair], meta: dict[str, Any]) -> dict[str, Any]:
    """Write summary.json, the plots, report.md and cases/<id>.toml; return the summary."""
    out_dir.mkdir(parents=True, exist_ok=True)
    summary = summarize(pairs)
    (out_dir / "summary.json").write_text(json.dumps(summary, indent=1))
    plots = _plots(pairs, out_dir)
    cases_dir = out_dir / "cases"
    cases_dir.mkdir(exist_ok=True)
    for c, o in pairs:
        if o.outcome != "landed":
            comment = (
                f"{c.case_id}: {o.outcome} ({o.cause}) {o.detail}\nreplay: avc-lander sim --case THIS_FILE"
            )
            if o.traceback:
                comment += "\n" + o.traceback.rstrip()
            (cases_dir / f"{c.case_id}.toml").write_text(c.to_toml(comment))
    (out_dir / "report.md").write_text(report_md(summary, pairs, meta, plots))
    return summary
