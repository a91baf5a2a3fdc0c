"""``avc-lander check``: preflight check against a live PX4 (or the mock) before a flight.

Listens on the service's link (same connection string, same config), sends the companion heartbeat,
reads the PX4 parameters offboard attitude control depends on (PARAM_REQUEST_READ), measures
telemetry rates and the TIMESYNC round trip, looks at signing, checks the config and times the
planner on this machine; prints a table and exits 0 only when nothing blocks a flight (1 otherwise,
2 on bad input). The verdict rules live in :mod:`companion.preflight` (sans-I/O); this module is the
I/O edge. MAVLink goes through mav_link's transport and codec: the codec does not model PARAM_VALUE,
TIMESYNC or SYSTEM_TIME, so a decoder subclass taps every decoded message on its way in, and
requests are built with the link's own encoder (pymavlink message factories).

Module import stays light (argparse only): the heavy imports happen in :func:`run`.
"""

from __future__ import annotations

import argparse
from typing import Any

DEFAULT_CONNECT = "udpin://0.0.0.0:14540"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--connect",
        default=DEFAULT_CONNECT,
        metavar="URL",
        help=f"PX4 link, as for `avc-lander run` (default {DEFAULT_CONNECT})",
    )
    parser.add_argument(
        "--carrier-connect",
        default=None,
        metavar="URL",
        help="the carrier's own link, as for `avc-lander run` (PX4 SITL's second instance: "
        "udpin://0.0.0.0:14541); default: the carrier comes on --connect",
    )
    parser.add_argument(
        "--carrier-sysid",
        type=int,
        default=None,
        metavar="N",
        help="carrier's MAVLink system id (default: the config's carrier.system_id); 0 = no carrier",
    )
    parser.add_argument("--config", default=None, metavar="FILE", help="service config (TOML)")
    parser.add_argument(
        "--timeout",
        type=float,
        default=10.0,
        metavar="S",
        help="how long to wait for PX4's first heartbeat (default 10 s)",
    )
    parser.add_argument(
        "--listen",
        type=float,
        default=3.0,
        metavar="S",
        help="observation window for rates, parameters, clock (default 3 s, at least 1)",
    )
    parser.add_argument("--skip-planner", action="store_true", help="do not build and time the planner")
    parser.add_argument("--json", default=None, metavar="FILE", help="also write the rows as JSON")


# ------------------------------------------------------------------------------------ I/O edge


def _make_tap_decoder(base: Any, config: Any, signing_key: bytes | None, monitor: Any, sink: Any) -> Any:
    """A mav_link Decoder that also shows every decoded message to ``sink`` (and the monitor)."""
    from companion.preflight import Heartbeat

    class TapDecoder(base):
        def _dispatch(self, m: Any, now_s: float) -> Any:
            try:
                mtype = m.get_type()
                sysid, compid = m.get_srcSystem(), m.get_srcComponent()
                header = getattr(m, "_header", None)
                signed = bool(header is not None and int(header.incompat_flags) & 1)
                monitor.on_message(sysid, compid, mtype, now_s, signed, int(m.get_seq()))
                if mtype == "HEARTBEAT":
                    monitor.on_heartbeat(
                        Heartbeat(
                            sysid,
                            compid,
                            int(m.type),
                            int(m.autopilot),
                            int(m.base_mode),
                            int(m.custom_mode),
                            now_s,
                        )
                    )
                sink(m, now_s)
            except Exception:  # the tap must never break the receive path
                pass
            return super()._dispatch(m, now_s)

    from mav_link.codec import frame_header

    def unknown(m: Any) -> None:
        # PX4's frames the dialect does not define still advance its sequence: counted, not lost
        h = frame_header(bytes(m.data))
        if h is not None:
            monitor.on_sequence(*h)

    dec = TapDecoder(config, signing_key=signing_key)
    dec.on_unknown = unknown
    return dec


class _Probe:
    """Collects PARAM_VALUE, TIMESYNC, SYSTEM_TIME and STATUSTEXT for the preflight monitor."""

    def __init__(self, monitor: Any, vehicle_sysid: int):
        self.monitor = monitor
        self.vehicle_sysid = vehicle_sysid
        self.params: dict[str, float] = {}
        self.px4 = True  # PX4 encodes integer params bytewise (set from the heartbeat's autopilot)
        self.pending_ts1: dict[int, float] = {}  # ts1 (ns) -> local send time (s)

    def __call__(self, m: Any, now_s: float) -> None:
        import time

        from companion.preflight import TimesyncSample, decode_param_value

        mtype = m.get_type()
        sysid = m.get_srcSystem()
        if mtype == "STATUSTEXT":
            text = m.text.decode("utf-8", "replace") if isinstance(m.text, bytes) else str(m.text)
            self.monitor.on_status_text(sysid, int(m.severity), text.rstrip("\x00"))
            return
        if sysid != self.vehicle_sysid:
            return
        if mtype == "PARAM_VALUE":
            pid = m.param_id
            name = (pid.decode("ascii", "replace") if isinstance(pid, bytes) else str(pid)).split("\x00")[0]
            value = float(m.param_value)
            ptype = int(m.param_type)
            self.params[name] = decode_param_value(value, ptype) if self.px4 else value
        elif mtype == "TIMESYNC":
            tc1, ts1 = int(m.tc1), int(m.ts1)
            sent = self.pending_ts1.pop(ts1, None)
            if tc1 != 0 and sent is not None:
                self.monitor.on_timesync(TimesyncSample(sent, now_s, tc1 * 1e-9))
        elif mtype == "SYSTEM_TIME":
            self.monitor.on_system_time(int(m.time_unix_usec) * 1e-6, time.time())


async def _observe(args: argparse.Namespace, exp: Any, carrier_frame: Any, key: bytes | None) -> list[Any]:
    import asyncio
    import time

    from companion import preflight as pf
    from mav_link.codec import MAV_AUTOPILOT_PX4, Decoder, DecoderConfig
    from mav_link.transport import LinkClosed, TlogReplayLink, open_link, start_heartbeat
    from planning.errors import InputError

    mon = pf.LinkMonitor()
    probe = _Probe(mon, exp.vehicle_system_id)
    dcfg = DecoderConfig(
        vehicle_system_id=exp.vehicle_system_id,
        carrier_system_id=exp.carrier_system_id,
        carrier_frame=carrier_frame,
    )
    decoder = _make_tap_decoder(Decoder, dcfg, key, mon, probe)

    async def open_(url: str) -> Any:  # every link shares the decoder: one monitor, one carrier state
        return await open_link(
            url, dcfg, system_id=exp.vehicle_system_id, component_id=191, signing_key=key, decoder=decoder
        )

    link = await open_(args.connect)
    replay = isinstance(link, TlogReplayLink)
    carrier_link = None
    if args.carrier_connect and not replay:
        try:
            carrier_link = await open_(args.carrier_connect)
        except BaseException:
            await link.close()
            raise
    hb_task = None if replay else start_heartbeat(link, 1.0)
    vid = exp.vehicle_system_id
    mav = link.encoder.mav
    listened = 0.0
    try:
        t0 = time.monotonic()
        if isinstance(link, TlogReplayLink):  # a recorded log: all of it, as fast as it reads
            bound_s = max(60.0, 10.0 * args.timeout)
            try:
                await asyncio.wait_for(link.finished.wait(), bound_s)
            except TimeoutError:
                raise InputError(f"{args.connect}: replay not finished after {bound_s:.0f} s") from None
            listened = mon.window_s_at(vid, link.now_s())
        while not replay and mon.autopilot_heartbeat(vid) is None and time.monotonic() - t0 < args.timeout:
            await asyncio.sleep(0.05)
        if not replay:
            listened = time.monotonic() - t0
        hb = mon.autopilot_heartbeat(vid)
        if hb is not None and not replay:
            probe.px4 = hb.autopilot == MAV_AUTOPILOT_PX4
            t1 = time.monotonic()
            window = max(1.0, float(args.listen))
            next_param = next_ts = t1
            while (now := time.monotonic()) - t1 < window:
                if now >= next_param:  # (re-)request what is still missing, every 0.5 s
                    for name in pf.ALL_PARAMS:
                        if name not in probe.params:
                            await link.send(mav.param_request_read_encode(vid, 1, name.encode("ascii"), -1))
                    next_param = now + 0.5
                if now >= next_ts:
                    ts1 = time.monotonic_ns()
                    probe.pending_ts1[ts1] = ts1 * 1e-9
                    await link.send(mav.timesync_encode(0, ts1))
                    next_ts = now + 0.25
                await asyncio.sleep(0.02)
            listened += time.monotonic() - t1
        mon.finish(link.now_s())
    except LinkClosed:
        mon.finish(link.now_s())
    finally:
        if hb_task is not None:
            hb_task.cancel()
            await asyncio.gather(hb_task, return_exceptions=True)
        veh, car = link.vehicle, link.carrier
        counters = link.counters().decoder
        await link.close()
        if carrier_link is not None:
            await carrier_link.close()
    facts = pf.StateFacts(
        vehicle_has_kinematics=bool(veh is not None and veh.has_kinematics),
        vehicle_armed=bool(veh is not None and veh.armed),
        vehicle_mode=veh.mode_name if veh is not None else "UNKNOWN",
        vehicle_landed_state=veh.landed_state.name if veh is not None else "UNDEFINED",
        carrier_frame_source=car.frame_source.name if car is not None else None,
        bad_signature=counters.bad_signature,
        bad_crc=counters.bad_crc,
        decoded=counters.decoded,
    )
    rows: list[Any] = pf.check_link(mon, facts, exp, listened, live=not replay)
    if replay:
        rows.append(
            pf.CheckRow("px4", "parameters", pf.Status.INFO, "not readable from a recorded log", "-", "")
        )
    elif mon.autopilot_heartbeat(vid) is not None:
        rows += pf.check_params(probe.params, exp)
    return rows


UNIT_PATH = "/etc/systemd/system/avc-lander.service"


def _host_rows() -> list[Any]:
    import os
    from pathlib import Path

    from companion import preflight as pf

    unit = Path(UNIT_PATH)
    text = unit.read_text(errors="replace") if unit.is_file() else None
    return pf.check_host(os.getloadavg()[0], os.cpu_count() or 1, text, UNIT_PATH)


def _time_planner(scenario: Any, exp: Any) -> list[Any]:
    import time

    from companion import preflight as pf
    from planning.planner import Planner

    try:
        t0 = time.perf_counter()
        planner = Planner(scenario)
        build_ms = (time.perf_counter() - t0) * 1e3
        warm_ms = planner.warm_up()
        t0 = time.perf_counter()
        first = planner.plan(scenario.start_state, 0.0)
        first_ms = (time.perf_counter() - t0) * 1e3
        replans: list[float] = []
        prev = first.plan
        if prev.usable:
            for k in range(1, 4):  # as the service does: from the plan's own state, warm-started
                t_now = 0.1 * k
                x = prev.sample(t_now - prev.t0_s).state
                t0 = time.perf_counter()
                res = planner.plan(x, t_now, warm_start=prev)
                replans.append((time.perf_counter() - t0) * 1e3)
                if res.plan.usable:
                    prev = res.plan
        thrust = first.plan.rotor_thrust_n
        max_n = float(thrust.sum(axis=1).max()) if first.plan.usable and len(thrust) else float("nan")
        timing = pf.PlannerTiming(
            scenario=scenario.name,
            build_ms=build_ms,
            warm_up_ms=warm_ms,
            first_plan_ms=first_ms,
            replan_ms=tuple(replans),
            max_collective_thrust_n=max_n,
            status=str(first.plan.status),
        )
    except Exception as exc:  # any planner failure is a row, not a traceback
        return pf.check_planner(None, exp, error=f"{type(exc).__name__}: {exc}")
    return pf.check_planner(timing, exp)


def run(args: argparse.Namespace) -> int:
    import asyncio
    import dataclasses
    import json
    import math

    from companion import preflight as pf
    from companion.config import flight_scenario, load_config
    from mav_link.connection import parse_connection
    from mav_link.signing import load_key
    from planning.errors import InputError

    if not (math.isfinite(args.timeout) and args.timeout > 0):
        raise InputError(f"--timeout {args.timeout}: must be > 0 s")
    if not (math.isfinite(args.listen) and args.listen > 0):
        raise InputError(f"--listen {args.listen}: must be > 0 s")
    parse_connection(args.connect)  # bad URL -> InputError before anything opens
    if args.carrier_connect is not None:
        parse_connection(args.carrier_connect)
        if args.carrier_connect == args.connect:
            raise InputError(f"--carrier-connect {args.carrier_connect}: the same link as --connect")
    cfg = load_config(args.config)
    scenario = flight_scenario(cfg)
    exp = pf.expectations_from_config(cfg, scenario.params)
    if args.carrier_sysid is not None:
        if not 0 <= args.carrier_sysid <= 255:
            raise InputError(f"--carrier-sysid {args.carrier_sysid}: must be in 0..255")
        if args.carrier_sysid == exp.vehicle_system_id:
            raise InputError(f"--carrier-sysid {args.carrier_sysid}: must differ from the vehicle's")
        exp = dataclasses.replace(exp, carrier_system_id=args.carrier_sysid or None)
    key = load_key(cfg.signing.key_file) if cfg.signing.key_file else None

    print(
        f"avc-lander check: {args.connect}, vehicle {exp.vehicle_system_id}, carrier "
        f"{exp.carrier_system_id}"
        + (f" on {args.carrier_connect}" if args.carrier_connect else "")
        + f", scenario {exp.scenario}",
        flush=True,
    )
    rows = pf.check_config(exp)
    rows += _host_rows()
    rows += asyncio.run(_observe(args, exp, cfg.carrier.frame, key))
    if args.skip_planner:
        rows.append(pf.CheckRow("planner", "planner", pf.Status.INFO, "skipped (--skip-planner)", "-", ""))
    else:
        rows += _time_planner(scenario, exp)
    print(pf.format_table(rows), flush=True)
    if args.json:
        with open(args.json, "w", encoding="utf-8") as fh:
            json.dump({"ok": pf.flight_ok(rows), "rows": pf.rows_to_json(rows)}, fh, indent=2)
    return pf.exit_code(rows)
