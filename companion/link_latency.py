"""The setpoint round trip, measured in flight from PX4's own echo of what it tracks (pure).

The state the core plans from was measured ``downlink`` before it arrived, and a setpoint sent now
acts ``uplink`` later: the tracker must predict over the state's age plus both. Neither is known
on the companion (``position_time_s`` is the receive time), but their sum is measurable: PX4
streams ATTITUDE_TARGET, the setpoint its attitude controller is tracking. An echo of setpoint
``k`` received at ``t`` says the round trip was at most ``t - sent_k`` (it had arrived) and, as
the next setpoint followed one send period later and did not show, at least that less one period.
The waits for the next ATTITUDE_TARGET and any receive jitter only add: the smallest ``t - sent_k``
of a window, less half the send period, is the estimate (within half a period, 10 ms at 50 Hz;
when the two clocks keep one phase, as in a virtual flight, the window does not narrow further).

On the campaign's px4-sih cases, predicting over the case's whole latency (26-39 ms uplink plus
20 ms downlink there) turned 5 of 6 touchdowns at 0.51-0.95 m/s into landings."""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass
from itertools import pairwise


@dataclass(frozen=True)
class RoundTripConfig:
    """``window``: samples the estimate is the minimum of (recent ones: latency may change);
    ``min_samples``: before this many, no estimate; ``max_s``: samples above this are not echoes of
    ours (a stale stream, a pause): dropped; ``history_s``: sent setpoints kept for matching;
    ``match_tol``: |echo - sent| for a match (PX4 streams the thrust as the norm of a float32
    vector); ``unique_tol``: another sent value this close makes the match ambiguous: no sample."""

    window: int = 40
    min_samples: int = 5
    max_s: float = 0.25
    history_s: float = 1.0
    match_tol: float = 2e-6
    unique_tol: float = 2e-5


class RoundTripEstimator:
    """Sent thrusts in, echoes in, the round trip (s) out. Times: one driver clock, seconds."""

    def __init__(self, config: RoundTripConfig | None = None) -> None:
        self.config = config or RoundTripConfig()
        self._sent: deque[tuple[float, float]] = deque()  # (send time, normalized thrust)
        self._samples: deque[float] = deque(maxlen=self.config.window)  # t_echo - t_sent (s)
        self.echoes = 0
        self.matched = 0

    def sent(self, t_s: float, thrust: float) -> None:
        """A setpoint left at ``t_s`` with normalized thrust ``thrust``."""
        if not math.isfinite(thrust):
            return
        self._sent.append((t_s, thrust))
        horizon = t_s - self.config.history_s
        while self._sent and self._sent[0][0] < horizon:
            self._sent.popleft()

    def echo(self, t_s: float, thrust: float) -> float | None:
        """PX4's echo received at ``t_s``; the sample it gave (s), None when it matched no single
        setpoint sent before it (repeated values, a setpoint of somebody else, a stale echo)."""
        self.echoes += 1
        c = self.config
        near = [(ts, v) for ts, v in self._sent if ts <= t_s and abs(v - thrust) <= c.unique_tol]
        if len(near) != 1 or abs(near[0][1] - thrust) > c.match_tol:
            return None  # none, or ambiguous: another value sent this close
        upper = t_s - near[0][0]
        if not 0.0 <= upper <= c.max_s:
            return None
        self.matched += 1
        self._samples.append(upper)
        return upper

    @property
    def send_period_s(self) -> float:
        """Median interval (s) between the recent sends (0 with fewer than two)."""
        t = [ts for ts, _ in self._sent]
        if len(t) < 2:
            return 0.0
        d = sorted(b - a for a, b in pairwise(t))
        return d[len(d) // 2]

    @property
    def round_trip_s(self) -> float | None:
        """The smallest recent sample less half the send period (>= 0); None before
        ``min_samples``."""
        if len(self._samples) < self.config.min_samples:
            return None
        return max(min(self._samples) - 0.5 * self.send_period_s, 0.0)


class ThrustHistory:
    """The collective thrusts sent, to know which one was acting when a measurement was taken (any
    unit: the core keeps one history in newtons, for its state filter, and one normalized, for the
    hover-thrust estimate).

    A measurement received at ``t`` was taken about one downlink earlier, and the thrust acting
    then had been sent one uplink before that: the one sent at ``t - lag`` with ``lag`` the round
    trip (plus any configured actuation delay). With the last sent thrust instead, the state
    filter explained the delay's mismatch as an external acceleration: its vertical estimate swung
    -2.6 .. +1.6 m/s^2 in half a second whenever the thrust changed (campaign, px4-sih, 51 ms of
    latency) and the NMPC chased it. Times: the driver's clock, seconds."""

    def __init__(self, initial_n: float, keep_s: float = 1.0) -> None:
        self._sent: deque[tuple[float, float]] = deque()
        self._initial_n = float(initial_n)
        self.keep_s = keep_s

    def sent(self, t_s: float, thrust_n: float) -> None:
        if not math.isfinite(thrust_n):
            return
        self._sent.append((t_s, float(thrust_n)))
        while len(self._sent) > 1 and self._sent[1][0] < t_s - self.keep_s:
            self._sent.popleft()

    def clear(self, thrust_n: float) -> None:
        """Forget the history (the stream restarts): ``thrust_n`` acts until the next send."""
        self._sent.clear()
        self._initial_n = float(thrust_n)

    def acting_at(self, t_s: float) -> float:
        """The thrust sent last at or before ``t_s`` (N); the oldest kept, or the initial one."""
        for ts, f in reversed(self._sent):
            if ts <= t_s:
                return f
        return self._sent[0][1] if self._sent else self._initial_n

    def schedule(self, t0_s: float, t1_s: float) -> list[tuple[float, float]]:
        """``[(duration_s, thrust_n), ...]`` covering send times [t0, t1]: the thrusts that act
        over that window one lag later (the window's part after the last send: the last thrust)."""
        if t1_s <= t0_s:
            return []
        out: list[tuple[float, float]] = []
        t, f = t0_s, self.acting_at(t0_s)
        for ts, fs in self._sent:
            if ts <= t0_s:
                continue
            if ts >= t1_s:
                break
            out.append((ts - t, f))
            t, f = ts, fs
        out.append((t1_s - t, f))
        return out
