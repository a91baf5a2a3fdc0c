"""Shared helpers for the deploy tests: a systemd unit parser (duplicate keys allowed, as systemd
allows them) and the repository paths."""

from __future__ import annotations

from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]
DEPLOY = REPO / "deploy"


def parse_unit(path: Path) -> dict[str, list[tuple[str, str]]]:
    """[Section] -> [(key, value), ...] in file order; comments and blank lines skipped.
    Raises ValueError on a line that is neither (systemd would ignore it with a warning)."""
    sections: dict[str, list[tuple[str, str]]] = {}
    current: str | None = None
    for n, raw in enumerate(path.read_text(encoding="utf-8").splitlines(), 1):
        line = raw.strip()
        if not line or line.startswith(("#", ";")):
            continue
        if line.startswith("[") and line.endswith("]"):
            current = line[1:-1]
            if current in sections:
                raise ValueError(f"{path.name}:{n}: section [{current}] twice")
            sections[current] = []
            continue
        if current is None or "=" not in line:
            raise ValueError(f"{path.name}:{n}: not a key=value line: {raw!r}")
        key, _, value = line.partition("=")
        sections[current].append((key.strip(), value.strip()))
    return sections


def values(sections: dict[str, list[tuple[str, str]]], section: str, key: str) -> list[str]:
    return [v for k, v in sections.get(section, []) if k == key]


@pytest.fixture
def repo() -> Path:
    return REPO
