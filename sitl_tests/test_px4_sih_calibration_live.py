"""The calibration of the ``px4-sih`` profile, live: record the step sequence from genuine PX4 SIH
now (``sitl_tests/record_px4_sih_steps.py``) and compare the mock with it, each figure within 20 %.

Runs where ``AVC_PX4_BUILD`` names a ``px4_sitl_default`` build (see shared/PX4-SITL.md and the
README); skipped otherwise. ``AVC_PX4_INSTANCE`` (default 6) picks PX4's instance, i.e. its ports
(onboard link 14580+I / 14540+I, ground truth 19410+I), so it can run beside other SITL tests.
About 2 minutes.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from mav_link.mock.calibration import compare, read_tlog

REPO = Path(__file__).resolve().parent.parent
BUILD = os.environ.get("AVC_PX4_BUILD", "")

pytestmark = [
    pytest.mark.sitl,
    pytest.mark.slow,
    pytest.mark.skipif(
        not (BUILD and (Path(BUILD) / "bin" / "px4").is_file()),
        reason="AVC_PX4_BUILD does not name a PX4 px4_sitl_default build",
    ),
]


@pytest.mark.timeout(420)
def test_px4_sih_profile_matches_a_fresh_px4_sih_recording_within_20_percent(tmp_path: Path) -> None:
    instance = int(os.environ.get("AVC_PX4_INSTANCE", "6"))
    out, truth = tmp_path / "steps.tlog", tmp_path / "truth.tlog"
    r = subprocess.run(
        [
            sys.executable,
            str(REPO / "sitl_tests" / "record_px4_sih_steps.py"),
            "--instance",
            str(instance),
            "--out",
            str(out),
            "--truth-out",
            str(truth),
        ],
        capture_output=True,
        text=True,
        timeout=360,
    )
    assert r.returncode == 0, r.stdout + r.stderr
    assert "disarmed" in r.stdout, r.stdout  # the sequence ran to the end (PX4 disarmed by landing)
    table = compare(read_tlog(out), read_tlog(truth), instance + 1)
    lines = "\n".join(f"{k}: PX4 {a:.3f}  mock {b:.3f}" for k, (a, b) in table.items())
    for k, (px4_v, mock_v) in table.items():
        assert np.isfinite(px4_v) and px4_v > 0, (k, lines)
        assert mock_v == pytest.approx(px4_v, rel=0.2), (k, lines)
