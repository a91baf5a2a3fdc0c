"""The setpoint round trip from PX4's ATTITUDE_TARGET echo (companion.link_latency), on a
simulated link with its own clock, and in a flight against the mock with a command latency."""

from __future__ import annotations

import math

import numpy as np
import pytest

from companion.link_latency import RoundTripEstimator


def _fly_link(up_s: float, down_s: float, seconds: float = 3.0, seed: int = 0) -> RoundTripEstimator:
    """Setpoints at 50 Hz with distinct thrusts; PX4 publishes each ``up_s`` after it was sent
    and streams the latest at 10 Hz on its own clock (random phase), received ``down_s`` later."""
    rng = np.random.default_rng(seed)
    est = RoundTripEstimator()
    sends = [(k * 0.02, 0.5 + 0.1 * math.sin(0.37 * k) + 1e-4 * k) for k in range(int(seconds / 0.02))]
    phase = float(rng.uniform(0.0, 0.1))
    events: list[tuple[float, str, float]] = [(t, "send", v) for t, v in sends]
    t_px4 = phase
    while t_px4 < seconds:
        shown = [v for t, v in sends if t + up_s <= t_px4]
        if shown:
            events.append((t_px4 + down_s + float(rng.uniform(0.0, 0.002)), "echo", shown[-1]))
        t_px4 += 0.1 * (1.0 + 1e-3)  # PX4's clock runs a little apart: the phase drifts
    for t, kind, v in sorted(events):
        if kind == "send":
            est.sent(t, v)
        else:
            est.echo(t, float(np.float32(v)))  # the wire carries float32
    return est


@pytest.mark.parametrize(("up_s", "down_s"), [(0.002, 0.001), (0.03, 0.02), (0.06, 0.04)])
def test_round_trip_within_half_a_send_period(up_s: float, down_s: float) -> None:
    est = _fly_link(up_s, down_s)
    assert est.matched >= 20
    rtt = est.round_trip_s
    assert rtt is not None and abs(rtt - (up_s + down_s)) <= 0.011, (rtt, up_s + down_s)


def test_no_estimate_before_enough_samples_and_repeated_values_give_none() -> None:
    est = RoundTripEstimator()
    for k in range(50):
        est.sent(k * 0.02, 0.085)  # the idle stream: one value over and over
    assert est.echo(1.05, 0.085) is None  # which one? no sample
    assert est.echo(1.06, 0.4321) is None  # never sent
    assert est.round_trip_s is None and est.matched == 0
    est2 = RoundTripEstimator()
    for k in range(4):
        est2.sent(k * 0.02, 0.3 + 0.01 * k)
        est2.echo(k * 0.02 + 0.03, 0.3 + 0.01 * k)
    assert est2.matched == 4 and est2.round_trip_s is None  # min_samples 5


def test_a_stale_echo_is_not_a_sample() -> None:
    est = RoundTripEstimator()
    est.sent(0.0, 0.42)
    for k in range(1, 40):
        est.sent(k * 0.02, 0.5 + 0.001 * k)
    assert est.echo(0.78, 0.42) is None  # 0.78 s: longer than any round trip (max_s)


@pytest.mark.slow
def test_in_a_flight_the_core_measures_the_mocks_command_latency() -> None:
    """paper-4 on the mock with 40 ms of command latency: the report's measured round trip is
    that, within one send period (the tick phase and the echo stream are locked in virtual time)."""
    from companion.config import config_from_dict
    from companion.replanner import make_planner
    from companion.virtual import VirtualFlight, mock_world

    cfg = config_from_dict({"scenario": "paper-4"})
    planner = make_planner(cfg)
    planner.warm_up()
    vf = VirtualFlight(
        cfg, mock_world(["--scenario", "paper-4", "--latency-ms", "40"]), compute_s=0.15, planner=planner
    )
    rep = vf.run(40.0)
    rt = rep["round_trip_ms"]
    assert rt["matched"] >= 20, rt
    assert rt["estimate"] is not None and 40.0 - 5.0 <= rt["estimate"] <= 40.0 + 25.0, rt
    assert rt["used"] == pytest.approx(rt["estimate"])


def test_thrust_history_gives_the_thrust_sent_one_lag_before() -> None:
    from companion.link_latency import ThrustHistory

    h = ThrustHistory(9.8)
    assert h.acting_at(1.0) == 9.8  # nothing sent: the initial thrust
    for k in range(10):
        h.sent(0.02 * k, 10.0 + k)
    assert h.acting_at(0.05) == 12.0  # sent at 0.04
    assert h.acting_at(-1.0) == 10.0  # before the oldest kept: the oldest
    sched = h.schedule(0.05, 0.12)
    assert [f for _, f in sched] == [12.0, 13.0, 14.0, 15.0]
    assert sum(d for d, _ in sched) == pytest.approx(0.07)
    assert h.schedule(0.2, 0.1) == []
    h.clear(5.0)
    assert h.acting_at(1.0) == 5.0


def test_the_filter_fed_the_thrust_that_acted_sees_no_phantom_disturbance() -> None:
    """A vertical point mass whose thrust acts ``lag`` after it was commanded, thrust steps every
    0.3 s: fed the last commanded thrust, the state filter explains the delay as an external
    acceleration (what swung -2.6 .. +1.6 m/s^2 on the campaign); fed the thrust sent one lag
    earlier (ThrustHistory), it sees next to none."""
    from companion.link_latency import ThrustHistory
    from tracking.estimator import StateFilter

    m, g, lag, dt = 1.0, 9.8077, 0.06, 0.02
    hist = ThrustHistory(m * g)
    naive, aligned = StateFilter(m, g), StateFilter(m, g)
    z = vz = 0.0
    cmd_log: list[tuple[float, float]] = []
    worst = {"naive": 0.0, "aligned": 0.0}
    x = np.zeros(13)
    x[6] = 1.0
    for k in range(300):
        t = k * dt
        if k > 0:  # the step that ends now, flown with the thrust sent one lag before it began
            acting = next((f for ts, f in reversed(cmd_log) if ts <= t - dt - lag + 1e-9), m * g)
            az = acting / m - g
            z += vz * dt + 0.5 * az * dt * dt
            vz += az * dt
        x[2], x[5] = z, vz
        naive.update(t, x, cmd_log[-1][1] if cmd_log else m * g)  # the last thrust commanded
        aligned.update(t, x, hist.acting_at(t - dt / 2 - lag))
        cmd = m * g * (1.3 if (k // 15) % 2 == 0 else 0.7)
        cmd_log.append((t, cmd))
        hist.sent(t, cmd)
        if t > 1.0:
            worst["naive"] = max(worst["naive"], abs(float(naive.bias[2])))
            worst["aligned"] = max(worst["aligned"], abs(float(aligned.bias[2])))
    assert worst["naive"] > 0.5  # measured 0.69 m/s^2 (the true disturbance is 0)
    assert worst["aligned"] < 0.05  # measured 0.011
