"""The lander's true position against the host's monotonic clock, for comparing a real-time flight
with its truth (``avc-lander demo``: the service's references at the same instants, both processes
on one host and one ``time.monotonic()``). Pure: the server samples it, the CLI writes it."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any


@dataclass
class TruthRecorder:
    """Samples ``(t_monotonic_s, true position ENU m)`` at least ``period_s`` apart on the host
    clock (10 ms: linear interpolation between samples then errs by < 0.1 mm at the mock's
    accelerations), at most ``max_samples`` of them (the first; 30 min at 100 Hz)."""

    period_s: float = 0.01
    max_samples: int = 180_000
    t_monotonic_s: list[float] = field(default_factory=list)
    pos_enu_m: list[list[float]] = field(default_factory=list)

    def sample(self, t_monotonic_s: float, pos_enu_m: Any) -> None:
        t = self.t_monotonic_s
        if len(t) >= self.max_samples or (t and t_monotonic_s - t[-1] < self.period_s):
            return
        t.append(float(t_monotonic_s))
        self.pos_enu_m.append([float(pos_enu_m[0]), float(pos_enu_m[1]), float(pos_enu_m[2])])

    def document(self, world: Any) -> dict[str, Any]:
        """The samples and what the world's truth says of the flight (the keys of ``avc-lander
        sim``'s ``truth`` block that the mock knows by itself)."""
        return {
            "t_monotonic_s": self.t_monotonic_s,
            "pos_enu_m": self.pos_enu_m,
            "crashed": bool(world.crashed),
            "crash_reason": world.crash_reason,
            "touchdown": bool(world.touchdown),
            "touchdown_speed_mps": world.touchdown_speed_mps,
            "max_ground_impact_mps": float(world.max_ground_impact_mps),
        }
