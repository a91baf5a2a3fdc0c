"""``avc-lander replay LOG.tlog``: the service's pipeline on a recorded log, nothing sent anywhere.

The guidance core (:class:`companion.virtual.CoreReplay`: the same core ``run`` drives) is fed every
decoded state and ticks on the log's clock; its decisions are in the report's ``guidance`` (REPORT.json's
keys; setpoints and commands counted, never sent). Beside it, as before: decoding (mav_link codec,
every packet counted), vehicle estimation (the tracker's state filter),
carrier estimation (the service's Kalman filter, carrier positions related to the vehicle's frame
through the global positions when the origins differ) and, when a carrier is present, a plan
(LC + SCP, the service's planner set-up) at each replan tick of the log's clock. Reports message
counts, rejected data, estimation residuals and prediction errors, and plan times. A log without
the carrier says so and exits 0. Light at import time.
"""

from __future__ import annotations

import argparse
import math
import sys
from collections import Counter
from typing import Any


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("log", metavar="LOG.tlog", help="recorded MAVLink log (.tlog)")
    parser.add_argument("--report", default=None, metavar="REPORT.json", help="write the replay report here")
    parser.add_argument("--config", default=None, metavar="FILE", help="service config (TOML)")
    parser.add_argument(
        "--vehicle-sysid", type=int, default=None, help="vehicle system id (default: config, 1)"
    )
    parser.add_argument(
        "--carrier-sysid", type=int, default=None, help="carrier system id (default: config, 2)"
    )
    parser.add_argument(
        "--replan-hz", type=float, default=1.0, help="plan ticks per second of log time (default 1)"
    )
    parser.add_argument("--max-plans", type=int, default=20, help="at most this many plans (default 20)")
    parser.add_argument(
        "--compute-ms",
        type=float,
        default=None,
        metavar="MS",
        help="the guidance core's plans arrive this long after they are asked for, in log time "
        "(default: each plan's measured compute time on this computer, as busy as it is)",
    )


def _pct(a: list[float], q: float) -> float | None:
    import numpy as np

    return float(np.percentile(a, q)) if a else None


def run(args: argparse.Namespace) -> int:
    import dataclasses
    import time
    from pathlib import Path

    import numpy as np

    from companion.carrier_estimator import CarrierEstimator, filter_config_for
    from companion.config import load_config
    from companion.status import write_json
    from mav_link.codec import Decoder, DecoderConfig
    from mav_link.states import CarrierState, VehicleState
    from mav_link.tlog import iter_tlog
    from planning.errors import InputError
    from tracking.estimator import StateFilter

    cfg = load_config(args.config)
    path = Path(args.log)
    if not path.is_file():
        raise InputError(f"{path}: no such log")
    if not (0.0 < args.replan_hz <= 50.0):
        raise InputError(f"--replan-hz {args.replan_hz}: must be in (0, 50]")
    if args.compute_ms is not None and not (0.0 <= args.compute_ms <= 10_000.0):
        raise InputError(f"--compute-ms {args.compute_ms}: must be in [0, 10000]")
    vsys = args.vehicle_sysid if args.vehicle_sysid is not None else cfg.vehicle.system_id
    csys = args.carrier_sysid if args.carrier_sysid is not None else cfg.carrier.system_id
    if vsys == csys:
        raise InputError(f"vehicle and carrier system ids must differ (both {vsys})")
    dec = Decoder(
        DecoderConfig(
            vehicle_system_id=vsys,
            carrier_system_id=csys,
            carrier_frame=cfg.carrier.frame,  # type: ignore[arg-type]
        )
    )
    types: Counter[str] = Counter()  # the message census: "SYSID:TYPE" -> count, from the decoder's taps

    def census(m: Any, _now_s: float = 0.0) -> None:
        types[f"{m.get_srcSystem()}:{m.get_type()}"] += 1

    dec.on_message, dec.on_unknown = census, census  # every valid frame, of a known id or not
    est = CarrierEstimator(filter_config_for(cfg.carrier))
    from companion.config import flight_scenario

    sc = flight_scenario(cfg)
    vfilt = StateFilter(sc.params.mass_kg, sc.params.gravity_mps2, drag_n_per_mps=sc.params.drag_n_per_mps)
    from companion.virtual import CoreReplay

    core_replay: CoreReplay | None = None
    frame_sources: Counter[str] = Counter()
    veh_resid: list[float] = []
    pred_err: dict[float, list[float]] = {0.5: [], 1.0: []}
    pending_preds: list[tuple[float, Any]] = []  # (check time, prediction)
    planner = None
    plan_ms: list[float] = []
    plan_status: Counter[str] = Counter()
    plan_rows: list[dict[str, Any]] = []
    next_tick: float | None = None
    records = 0
    t_first = t_last = math.nan
    wall0 = time.perf_counter()
    print(f"replay {path}: vehicle sysid {vsys}, carrier sysid {csys}", flush=True)
    for rec in iter_tlog(path):
        records += 1
        t = rec.t_s
        if records == 1:
            t_first = t
            next_tick = t + 1.0 / args.replan_hz
        t_last = t
        if core_replay is None:
            core_replay = CoreReplay(
                dataclasses.replace(
                    cfg,
                    vehicle=dataclasses.replace(cfg.vehicle, system_id=vsys),
                    carrier=dataclasses.replace(cfg.carrier, system_id=csys),
                ),
                t,
                compute_s=None if args.compute_ms is None else args.compute_ms / 1e3,
            )
        events = dec.feed_datagram(rec.data, t)
        for ev in events:
            core_replay.on_event(ev)
        core_replay.advance(t)
        for ev in events:
            if isinstance(ev, CarrierState):
                frame_sources[ev.frame_source.value] += 1
                est.update(ev.time_s, ev.pos_enu_m, ev.vel_enu_mps, ev.time_boot_ms)
                still = []
                for t_chk, pr in pending_preds:
                    if ev.time_s >= t_chk:
                        h = round(t_chk - pr.t_ref_s, 1)
                        if h in pred_err:
                            pred_err[h].append(float(np.linalg.norm(pr.position_m(ev.time_s) - ev.pos_enu_m)))
                    else:
                        still.append((t_chk, pr))
                pending_preds = still
            elif isinstance(ev, VehicleState) and ev.has_kinematics and ev.source_message == "ODOMETRY":
                assert ev.pos_enu_m is not None and ev.vel_enu_mps is not None
                assert ev.q_enu_flu_wxyz is not None and ev.rates_flu_radps is not None
                x = np.concatenate([ev.pos_enu_m, ev.vel_enu_mps, ev.q_enu_flu_wxyz, ev.rates_flu_radps])
                xf = vfilt.update(t, x, sc.params.mass_kg * sc.params.gravity_mps2)
                veh_resid.append(float(np.linalg.norm(xf[0:3] - x[0:3])))
        # replan tick (log clock)
        if next_tick is not None and t >= next_tick:
            next_tick = t + 1.0 / args.replan_hz
            car_ok = est.initialized and est.age_s(t) < cfg.timeouts.carrier_s and est.stats.updates >= 10
            if car_ok:
                pr = est.prediction()
                for h in pred_err:
                    pending_preds.append((pr.t_ref_s + h, pr))
            v = dec.vehicle
            airborne = v is not None and v.landed_state.name in ("IN_AIR", "LANDING", "TAKEOFF")
            if car_ok and airborne and v is not None and v.has_kinematics and len(plan_ms) < args.max_plans:
                if planner is None:
                    print("carrier present: building the planner", flush=True)
                    from companion.replanner import flight_planner

                    planner = flight_planner(sc, cfg.limits, cfg.mission.min_plan_height_m)
                    planner.warm_up()
                assert v.pos_enu_m is not None and v.vel_enu_mps is not None
                assert v.q_enu_flu_wxyz is not None and v.rates_flu_radps is not None
                x = np.concatenate([v.pos_enu_m, v.vel_enu_mps, v.q_enu_flu_wxyz, v.rates_flu_radps])
                w0 = time.perf_counter()
                try:
                    res = planner.plan(x, t, carrier=est.prediction())
                    status, tf = str(res.plan.status), float(res.plan.t_f_s)
                except Exception as exc:  # a failed plan is a result here, not a crash
                    status, tf = f"error {type(exc).__name__}", math.nan
                ms = (time.perf_counter() - w0) * 1e3
                plan_ms.append(ms)
                plan_status[status] += 1
                rel = x[0:3] - est.prediction().position_m(t)
                plan_rows.append(
                    {
                        "t_log_s": round(t - t_first, 3),
                        "status": status,
                        "ms": round(ms, 1),
                        "t_f_s": tf,
                        "rel_pos_m": [round(float(a), 3) for a in rel],
                    }
                )
                print(
                    f"  t={t - t_first:6.1f}s plan {status:<10} {ms:6.0f} ms  t_f {tf:5.2f} s  "
                    f"vehicle-carrier {np.round(rel, 2).tolist()} m",
                    flush=True,
                )
    c = dec.counters
    if n_bad := c.bad_crc + c.bad_signature + c.bad_data:  # pymavlink's BAD_DATA frames, as it names them
        types["0:BAD_DATA"] += n_bad
    carrier_seen = est.stats.updates > 0
    res_p = est.stats.residual_pos_m
    res_v = est.stats.residual_vel_mps
    report: dict[str, Any] = {
        "log": str(path),
        "records": records,
        "duration_s": (t_last - t_first) if records else 0.0,
        "replay_wall_s": time.perf_counter() - wall0,
        "messages": dict(sorted(types.items())),
        "decoder": c.as_dict(),
        "rejected": {
            "bad_crc": c.bad_crc,
            "bad_signature": c.bad_signature,
            "bad_data": c.bad_data,
            "truncated": c.truncated,
            "unknown_msgid": c.unknown_msgid,
            "rejected_values": c.rejected_values,
            "unsupported_frame": c.unsupported_frame,
            "foreign_system": c.foreign_system,
        },
        "carrier_present": carrier_seen,
        "carrier_frame_sources": dict(frame_sources),
        "carrier_estimator": {
            "updates": est.stats.updates,
            "rejected_outliers": est.stats.rejected_outliers,
            "duplicates": est.stats.duplicates,
            "resets": est.stats.resets,
            "turn_rate_radps": est.turn_rate_radps,
            "residual_pos_rms_m": float(np.sqrt(np.mean(np.square(res_p)))) if res_p else None,
            "residual_vel_rms_mps": float(np.sqrt(np.mean(np.square(res_v)))) if res_v else None,
            "prediction_error_m": {
                f"{h:.1f}s": {"p50": _pct(v, 50), "p95": _pct(v, 95), "n": len(v)}
                for h, v in pred_err.items()
            },
        },
        "vehicle_filter_residual_m": {
            "p50": _pct(veh_resid, 50),
            "p99": _pct(veh_resid, 99),
            "n": len(veh_resid),
        },
        "plans": len(plan_ms),
        "plan_ms": {"p50": _pct(plan_ms, 50), "p99": _pct(plan_ms, 99)},
        "plan_status": dict(plan_status),
        "plan_ticks": plan_rows,
        # the guidance core (the service's) fed from the log: what it decided, nothing sent
        "guidance": core_replay.summary() if core_replay is not None else None,
    }
    if args.report:
        write_json(args.report, report)
    print(
        f"{records} records over {report['duration_s']:.1f} s: {c.decoded} decoded, {c.bad_crc} bad CRC, "
        f"{c.bad_data} bad data, {c.truncated} truncated, {c.rejected_values} rejected values, "
        f"{c.foreign_system} from other systems"
    )
    g = report["guidance"]
    if g is not None:
        print(
            f"guidance core: {g['ticks']} ticks, final mission state {g['final_state']}, "
            f"{g['setpoints_computed_not_sent']} setpoints computed (none sent), "
            f"{g['plan_requests']} plan requests, transitions " + " -> ".join(m["to"] for m in g["mission"])
        )
    if not carrier_seen:
        print(f"no carrier (system {csys}) in this log: vehicle decoding and estimation only, no plans")
        return 0
    ce = report["carrier_estimator"]
    pe = ce["prediction_error_m"]
    print(
        f"carrier: {ce['updates']} samples ({', '.join(f'{k} {v}' for k, v in frame_sources.items())}), "
        f"residual RMS {ce['residual_pos_rms_m']:.3f} m, turn rate {ce['turn_rate_radps']:.2f} rad/s, "
        f"prediction error p50 {pe['0.5s']['p50']} m @0.5 s, {pe['1.0s']['p50']} m @1 s"
    )
    print(
        f"plans: {len(plan_ms)} ({dict(plan_status)}), p50 {report['plan_ms']['p50']} ms, "
        f"p99 {report['plan_ms']['p99']} ms"
    )
    sys.stdout.flush()
    return 0
