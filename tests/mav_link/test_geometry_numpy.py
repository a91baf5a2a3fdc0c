"""planning.geometry (numpy only) against the model's copies, and the codec without CasADi."""

from __future__ import annotations

import itertools
import math
import subprocess
import sys

import numpy as np

from planning import geometry as geo
from planning import model


def _random_unit_quats(n: int, seed: int = 1) -> np.ndarray:
    q = np.random.default_rng(seed).normal(size=(n, 4))
    return q / np.linalg.norm(q, axis=1, keepdims=True)


def test_rotation_product_and_yaw_agree_with_the_model_and_with_each_other() -> None:
    qs = _random_unit_quats(200)
    for a, b in itertools.pairwise(qs):
        r = geo.quat_to_rotmat(a)
        assert np.allclose(r, model.quat_to_rotmat(a), atol=1e-12)
        assert np.allclose(r @ r.T, np.eye(3), atol=1e-9) and math.isclose(
            np.linalg.det(r), 1.0, rel_tol=1e-9
        )
        ab = geo.quat_multiply(a, b)
        assert np.allclose(ab, model.quat_multiply(a, b), atol=1e-12)
        assert np.allclose(geo.quat_to_rotmat(ab), r @ geo.quat_to_rotmat(b), atol=1e-9)
        # yaw: direction of the body x axis projected on the world x-y plane (independent route)
        bx = r[:, 0]
        if math.hypot(bx[0], bx[1]) > 1e-3 and abs(r[2, 0]) < 0.99:
            assert math.isclose(math.cos(geo.yaw_from_quat(a) - math.atan2(bx[1], bx[0])), 1.0, abs_tol=1e-9)


def test_importing_the_codec_does_not_load_casadi() -> None:
    code = "import sys, mav_link.codec, mav_link.transport; sys.exit(1 if 'casadi' in sys.modules else 0)"
    assert subprocess.run([sys.executable, "-c", code], timeout=60).returncode == 0
