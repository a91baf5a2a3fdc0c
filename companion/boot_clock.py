"""When a PX4 sample was taken, on our clock, from its ``time_boot_ms`` and its receive time (pure).

A sample is placed at ``t = time_boot_ms / 1000 + offset``, where ``offset`` is the lower envelope
of ``receive - boot`` over the last ``window_s`` (the least-delayed messages), a line whose slope
is the rate at which the two clocks drift apart (from the envelope's two halves, within
``drift_max``), evaluated at the receive time. Queueing delays in our receive path (a busy
companion computer reads a socket late) then leave a sample as old as it is instead of making it
look fresh. Why the slope: genuine PX4 SITL (SIH) on a loaded host keeps time 1-3.5 % slower than the
wall clock; the window's plain minimum was then 20-70 ms old (README, carrier estimator).
Used for the carrier's samples (:class:`companion.carrier_estimator.CarrierEstimator`); no I/O.
"""

from __future__ import annotations

from collections import deque


class BootClock:
    """Feed (receive time s, ``time_boot_ms``) pairs to :meth:`measurement_time`."""

    def __init__(self, window_s: float = 2.0, drift_max: float = 0.1) -> None:
        self.window_s = window_s
        self.drift_max = drift_max
        self._offsets: deque[tuple[float, float]] = deque()  # (receive, receive - boot) in the window
        self.drift = 0.0  # s/s: how much faster our clock runs than the sender's boot clock

    def measurement_time(self, receive_s: float, time_boot_ms: int) -> float:
        """Our-clock time (s) at which the sample was taken; ``receive_s`` without a boot time.
        Never later than ``receive_s``."""
        if time_boot_ms <= 0:
            return receive_s
        boot_s = time_boot_ms / 1000.0
        q = self._offsets
        q.append((receive_s, receive_s - boot_s))
        while q[0][0] < receive_s - self.window_s:
            q.popleft()
        self.drift = self._drift(receive_s)
        d = self.drift
        # the line of slope d under every (receive, receive - boot) of the window, at receive_s
        offset = min(c + d * (receive_s - r) for r, c in q)
        return boot_s + offset

    def _drift(self, now_s: float) -> float:
        """Slope (s/s) of the lower envelope of receive - boot: the two halves' minima over the
        time between them; 0 until both halves hold a few samples."""
        half = now_s - 0.5 * self.window_s
        old = [(r, c) for r, c in self._offsets if r < half]
        new = [(r, c) for r, c in self._offsets if r >= half]
        if len(old) < 3 or len(new) < 3:
            return 0.0
        r_old, c_old = min(old, key=lambda rc: rc[1])
        r_new, c_new = min(new, key=lambda rc: rc[1])
        if r_new - r_old < 0.25 * self.window_s:
            return 0.0
        lim = self.drift_max
        return min(max((c_new - c_old) / (r_new - r_old), -lim), lim)
