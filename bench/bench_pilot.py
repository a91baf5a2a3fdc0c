"""Pilot messages benchmark: `.venv/bin/python bench/bench_pilot.py [--ticks N]`.

The cost of one tick of the service's pilot task (every 0.1 s: values in, ``PilotMessenger.drain``,
STATUSTEXT / NAMED_VALUE_FLOAT encoded and packed), fed a failsafe storm (a failsafe, a transition
and its outcome every tenth tick), beside the cost of encoding and packing one SET_ATTITUDE_TARGET
(the control loop does that 50 times a second) measured in the same run. Figures only.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from companion.mission import State
from companion.pilot import PilotMessenger, PilotText
from companion.safety import Fault
from mav_link.codec import Encoder


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--ticks", type=int, default=20000)
    n = ap.parse_args().ticks
    enc = Encoder(1)
    pm = PilotMessenger()
    sent = 0
    t0 = time.perf_counter()
    for i in range(n):
        t = i * 0.1
        pm.values(t, 2.0, 0.5)
        if i % 10 == 0:
            pm.transition(t, State.APPROACH, State.ABORT)
            pm.failsafe(t, Fault.CARRIER_STALE, "go-around 1/1", 0.6)
            pm.transition(t, State.ABORT, State.GO_AROUND)
        for m in pm.drain(t):
            msg = (
                enc.statustext(int(m.severity), m.text)
                if isinstance(m, PilotText)
                else enc.named_value_float(m.name, m.value)
            )
            enc.pack(msg)
            sent += 1
    pilot_us = (time.perf_counter() - t0) / n * 1e6
    q = np.array([1.0, 0.0, 0.0, 0.0])
    t0 = time.perf_counter()
    for i in range(n):
        enc.pack(enc.attitude_target(q, 0.5, time_boot_ms=i))
    sp_us = (time.perf_counter() - t0) / n * 1e6
    print(f"pilot tick (values + drain + encode + pack, storm input): {pilot_us:.1f} us")
    print(f"one SET_ATTITUDE_TARGET encode + pack (same run):        {sp_us:.1f} us")
    print(f"ratio {pilot_us / sp_us:.2f}; {sent} messages from {n} ticks ({n / 10:.0f} s at 10 Hz):")
    print(f"  {pm.stats.texts_sent} texts ({pm.stats.texts_merged} merged), {pm.stats.values_sent} values")


if __name__ == "__main__":
    main()
