#!/usr/bin/env python3
"""Write deploy/constraints.txt: the exact versions, in the venv that runs this, of avc-lander's
runtime dependencies and of the ``plot`` extra, with everything they pull in (the test tools are
left out). Run it with the venv the whole test suite just passed in:

    .venv/bin/python deploy/make-constraints.py > deploy/constraints.txt

``deploy/install.sh`` installs with these constraints; ``tests/deploy/test_aarch64_wheels.py``
checks that every one of them has aarch64 wheels for CPython 3.11 and 3.12.
"""

from __future__ import annotations

import platform
import sys
from importlib import metadata

from packaging.markers import default_environment
from packaging.requirements import Requirement
from packaging.utils import canonicalize_name

ROOT = "avc-lander"
EXTRAS = ("plot",)


def closure(root: str, extras: tuple[str, ...]) -> dict[str, str]:
    """Canonical name -> installed version of everything ``root[extras]`` needs here."""
    env = default_environment()
    found: dict[str, str] = {}
    todo: list[tuple[str, tuple[str, ...]]] = [(root, ("", *extras))]
    while todo:
        name, want = todo.pop()
        dist = metadata.distribution(name)
        for text in dist.requires or []:
            req = Requirement(text)
            if req.marker is not None and not any(req.marker.evaluate({**env, "extra": e}) for e in want):
                continue
            key = canonicalize_name(req.name)
            if key == canonicalize_name(root):
                continue  # a self-reference (an extra that includes another)
            if key not in found:
                found[key] = metadata.version(req.name)
                todo.append((req.name, ("", *sorted(req.extras))))
    return found


def main() -> int:
    pins = closure(ROOT, EXTRAS)
    print(f"# avc-lander's runtime dependencies and the [{','.join(EXTRAS)}] extra, exact versions the")
    print("# test suite passed with; made by deploy/make-constraints.py on")
    where = f"CPython {platform.python_version()} {sys.platform} {platform.machine()}"
    print(f"# {where}. Used by deploy/install.sh.")
    for key in sorted(pins):
        print(f"{key}=={pins[key]}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
