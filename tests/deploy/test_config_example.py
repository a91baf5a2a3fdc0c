"""deploy/config.toml mirrors companion.config exactly: loads, equals the defaults, every key of
every section present and commented."""

from __future__ import annotations

import dataclasses
import tomllib

from companion.config import ServiceConfig, load_config
from tests.deploy.conftest import DEPLOY

EXAMPLE = DEPLOY / "config.toml"


def test_example_loads_and_is_the_defaults() -> None:
    assert load_config(EXAMPLE) == ServiceConfig()


def test_every_config_key_is_present_and_commented() -> None:
    data = tomllib.loads(EXAMPLE.read_text())
    lines = EXAMPLE.read_text().splitlines()
    expected: set[tuple[str, str]] = set()
    for f in dataclasses.fields(ServiceConfig):
        default = getattr(ServiceConfig(), f.name)
        if dataclasses.is_dataclass(default):
            expected |= {(f.name, g.name) for g in dataclasses.fields(default)}
        else:
            expected.add(("", f.name))
    found = {("", k) for k, v in data.items() if not isinstance(v, dict)}
    found |= {(s, k) for s, v in data.items() if isinstance(v, dict) for k in v}
    assert found == expected
    for i, line in enumerate(lines):
        if "=" in line and not line.lstrip().startswith("#"):
            assert i > 0 and lines[i - 1].lstrip().startswith("#"), f"key without a comment: {line!r}"
