"""The genuine-PX4 suite: runs only where ``AVC_PX4_BUILD`` names a ``px4_sitl_default`` build
(see README, "Genuine PX4 SITL"); everywhere else (CI) every test here is skipped with that reason.
"""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path
from types import ModuleType

import pytest

_HARNESS = Path(__file__).resolve().parent / "harness.py"


def _load_harness() -> ModuleType:
    spec = importlib.util.spec_from_file_location("avc_px4_harness", _HARNESS)
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod  # dataclasses look their module up there
    spec.loader.exec_module(mod)
    return mod


harness = _load_harness()


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    if harness.px4_build_dir() is not None:
        return
    skip = pytest.mark.skip(reason="genuine PX4 SITL suite: set AVC_PX4_BUILD to a px4_sitl_default build")
    here = str(Path(__file__).resolve().parent)
    for item in items:
        if str(item.path).startswith(here):
            item.add_marker(skip)


@pytest.fixture
def px4() -> ModuleType:
    """The harness module (sitl_tests/px4/harness.py)."""
    return harness


@pytest.fixture
def px4_build() -> Path:
    build = harness.px4_build_dir()
    assert build is not None
    return build
