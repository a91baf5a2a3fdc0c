"""Benchmark: the mock's real-time factor with its full telemetry set, on one core.

Two measurements, both pinned to one CPU (``os.sched_setaffinity``):

1. **world** -- the sans-I/O core alone: 6-DoF physics at 2 ms (RK4 of the shared CasADi model),
   PX4-like control, contact checks, both vehicles' telemetry built and packed to MAVLink 2 bytes
   (~450 messages per simulated second). Real-time factor = simulated s / CPU s.
2. **udp** -- the real server on loopback at ``--speed`` x real time with a receiver counting what
   arrives: achieved sim/wall ratio, the world's CPU share and the worst lag behind the clock.

Usage: ``.venv/bin/python bench/bench_mock.py [--seconds 20] [--speed 2] [--profile ideal|px4-sih|PATH]``
"""

from __future__ import annotations

import argparse
import asyncio
import os
import platform
import time
from typing import Any

import numpy as np
from pymavlink.dialects.v20 import common as m

from mav_link.codec import Encoder
from mav_link.mock.px4_behaviour import MockConfig, MockWorld
from mav_link.mock.server import MockServer
from mav_link.mock.vehicle import Disturbances
from planning.scenario import load_scenario


def _config(scenario: str, **kw: Any) -> MockConfig:
    sc = load_scenario(scenario)
    d = Disturbances(
        wind_mean_enu_mps=(1.0, 0.0, 0.0),
        gust_std_mps=0.25,
        pos_noise_std_m=0.01,
        vel_noise_std_mps=0.01,
        att_noise_std_rad=0.0017,
        rate_noise_std_radps=0.005,
    )
    return MockConfig(
        params=sc.params,
        start_state=np.asarray(sc.start_state),
        carrier=sc.carrier,
        pad_offset_enu_m=np.asarray(sc.pad_offset_m),
        disturbances=d,
        scenario_name=sc.name,
        **kw,
    )


def _profile(name: str) -> Any:
    from mav_link.mock.profile import load_profile

    return None if name == "ideal" else load_profile(name)


def bench_world(scenario: str, seconds: float, mode: str, profile: str = "ideal") -> dict[str, float]:
    """CPU cost of the sans-I/O world per simulated second in one flight mode."""
    w = MockWorld(_config(scenario, start_on_ground=(mode == "ground idle"), profile=_profile(profile)))
    tx = m.MAVLink(None, srcSystem=1, srcComponent=191)
    encs = {s: Encoder(s, 1) for s in (1, 2)}  # as the server packs
    sp = m.MAVLink_set_attitude_target_message(0, 1, 1, 7, [1.0, 0, 0, 0], 0, 0, 0, 0.5)
    parser = m.MAVLink(None)
    parser.robust_parsing = True
    sp_msg = parser.parse_buffer(sp.pack(tx))[0]
    mode_cmd = parser.parse_buffer(
        m.MAVLink_command_long_message(1, 1, 176, 0, 1, 6, 0, 0, 0, 0, 0).pack(tx)
    )[0]
    n_out = 0
    t = 0.0
    next_sp = 0.0
    c0 = time.process_time()
    while t < seconds:
        t += 0.005
        if mode == "offboard 50 Hz" and t >= next_sp:
            w.handle(sp_msg, t)
            next_sp += 0.02
            if abs(t - 1.0) < 0.003:
                w.handle(mode_cmd, t)
        for o in w.advance(t):
            encs[o.src_system].pack(o.msg)
            n_out += 1
    cpu = time.process_time() - c0
    if mode == "offboard 50 Hz" and w.mode != (6, 0):
        raise RuntimeError(f"benchmark setup: expected OFFBOARD, mock is in {w.mode}")
    return {"sim_s": w.t_s, "cpu_s": cpu, "rtf": w.t_s / cpu, "msgs_per_sim_s": n_out / w.t_s}


class _Count(asyncio.DatagramProtocol):
    def __init__(self) -> None:
        self.n = 0

    def datagram_received(self, data: bytes, addr: tuple[str, int]) -> None:
        self.n += 1


async def _bench_udp(scenario: str, seconds: float, speed: float, profile: str = "ideal") -> dict[str, float]:
    loop = asyncio.get_running_loop()
    rx_t, rx = await loop.create_datagram_endpoint(_Count, local_addr=("127.0.0.1", 0))
    world = MockWorld(_config(scenario, profile=_profile(profile)))
    server = MockServer(
        world,
        ("127.0.0.1", 0),
        rx_t.get_extra_info("sockname")[:2],
        speed=speed,
        duration_s=seconds,
        log=lambda s: None,
    )
    c0 = time.process_time()
    st = await server.run()
    cpu = time.process_time() - c0
    rx_t.close()
    return {
        "sim_s": st.sim_time_s,
        "wall_s": st.wall_time_s,
        "achieved_speed": st.sim_time_s / st.wall_time_s,
        "process_cpu_s": cpu,
        "world_cpu_s": st.cpu_world_s,
        "capacity_rtf": st.realtime_factor_capacity,
        "max_lag_ms": st.max_lag_s * 1000,
        "datagrams_rx": rx.n,
        "datagrams_per_sim_s": rx.n / st.sim_time_s,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--seconds", type=float, default=20.0, help="simulated seconds per run")
    ap.add_argument("--speed", type=float, default=2.0, help="UDP run speed (x real time)")
    ap.add_argument("--scenario", default="paper-4")
    ap.add_argument("--cpu", type=int, default=None, help="core to pin to (default: the first)")
    ap.add_argument("--profile", default="ideal", help="mock profile (ideal, px4-sih or a TOML file)")
    a = ap.parse_args()
    if hasattr(os, "sched_setaffinity"):
        core = a.cpu if a.cpu is not None else min(os.sched_getaffinity(0))
        os.sched_setaffinity(0, {core})
        pinned = f"pinned to core {core}"
    else:
        pinned = "not pinned"
    print(
        f"# mock real-time factor, scenario {a.scenario}, profile {a.profile}, {pinned}, "
        f"{platform.processor() or platform.machine()}, "
        f"python {platform.python_version()}, load avg {os.getloadavg()[0]:.2f}"
    )
    print()
    print("| run | sim s | CPU s | real-time factor | messages / sim s |")
    print("|---|---:|---:|---:|---:|")
    for mode in ("loiter (airborne hold)", "offboard 50 Hz", "ground idle"):
        r = bench_world(a.scenario, a.seconds, mode, a.profile)
        print(
            f"| world: {mode} | {r['sim_s']:.1f} | {r['cpu_s']:.2f} | {r['rtf']:.1f}x | "
            f"{r['msgs_per_sim_s']:.0f} |"
        )
    u = asyncio.run(_bench_udp(a.scenario, a.seconds, a.speed, a.profile))
    print()
    print(
        f"| udp server at {a.speed}x | sim s | wall s | achieved speed | process CPU s | "
        f"world capacity | max lag ms | datagrams / sim s |"
    )
    print("|---|---:|---:|---:|---:|---:|---:|---:|")
    print(
        f"| loopback, 1 receiver | {u['sim_s']:.1f} | {u['wall_s']:.1f} | {u['achieved_speed']:.2f}x | "
        f"{u['process_cpu_s']:.2f} | {u['capacity_rtf']:.1f}x | {u['max_lag_ms']:.1f} | "
        f"{u['datagrams_per_sim_s']:.0f} |"
    )
    print()
    print("real-time factor > 1 means one core keeps up with real time with the full telemetry set.")


if __name__ == "__main__":
    main()
