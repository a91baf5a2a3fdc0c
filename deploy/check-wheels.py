#!/usr/bin/env python3
"""Does every pin of deploy/constraints.txt install on a companion computer (aarch64) from wheels?

For each CPython version (default 3.11 and 3.12) pip's own resolver resolves all the pins at once
for linux aarch64 (manylinux_2_17 .. manylinux_2_28 and manylinux2014 tags), binary wheels only,
without installing anything (``pip install --dry-run --report``). It fails, naming the package,
when a pin has no such wheel (then each pin is tried alone to say which), or when the resolution
needs a package the constraints file does not pin (an aarch64-only dependency).

    python deploy/check-wheels.py                        # deploy/constraints.txt, 3.11 and 3.12
    python deploy/check-wheels.py --python 3.12 --constraints FILE --arch x86_64

Needs the package index (pip's usual configuration); exit 0 all resolved, 1 not, 2 bad input.
Run by tests/deploy/test_aarch64_wheels.py (marked slow: the full suite and CI run it).
"""

from __future__ import annotations

import argparse
import json
import re
import subprocess
import sys
import tempfile
from pathlib import Path

DEFAULT_CONSTRAINTS = Path(__file__).resolve().parent / "constraints.txt"
PIN = re.compile(r"^([A-Za-z0-9][A-Za-z0-9._-]*)==([^\s;#]+)\s*(?:#.*)?$")


def canonical(name: str) -> str:
    return re.sub(r"[-_.]+", "-", name).lower()


def read_pins(path: Path) -> dict[str, str]:
    """Canonical name -> version; every non-comment line must be NAME==VERSION."""
    pins: dict[str, str] = {}
    for n, line in enumerate(path.read_text().splitlines(), 1):
        s = line.strip()
        if not s or s.startswith("#"):
            continue
        m = PIN.match(s)
        if m is None:
            raise ValueError(f"{path}:{n}: {s!r} is not NAME==VERSION")
        pins[canonical(m.group(1))] = m.group(2)
    if not pins:
        raise ValueError(f"{path}: no pins")
    return pins


def platforms(arch: str) -> list[str]:
    """manylinux_2_28 down to manylinux_2_17 (= manylinux2014) for ``arch``."""
    return [f"manylinux_2_{v}_{arch}" for v in range(28, 16, -1)] + [f"manylinux2014_{arch}"]


def pip_dry_run(reqs: list[str], python: str, arch: str, no_deps: bool = False) -> tuple[int, str, dict]:
    """(exit status, pip's output, the --report JSON) of resolving ``reqs`` for CPython ``python``."""
    with tempfile.TemporaryDirectory(prefix="avc-wheels-") as tmp:
        report = Path(tmp) / "report.json"
        cmd = [
            sys.executable,
            "-m",
            "pip",
            "install",
            "--dry-run",
            "--ignore-installed",
            "--disable-pip-version-check",
            "--no-input",
            "--quiet",
            "--target",
            str(Path(tmp) / "target"),  # required by pip with --platform; nothing is written there
            "--only-binary=:all:",
            "--implementation",
            "cp",
            "--python-version",
            python,
            *[a for p in platforms(arch) for a in ("--platform", p)],
            "--report",
            str(report),
            *(["--no-deps"] if no_deps else []),
            *reqs,
        ]
        r = subprocess.run(cmd, capture_output=True, text=True, timeout=900)
        data = json.loads(report.read_text()) if report.is_file() else {}
    out = "\n".join(x for x in (r.stdout + r.stderr).splitlines() if "is ignored" not in x)
    return r.returncode, out, data


def check(pins: dict[str, str], python: str, arch: str) -> list[str]:
    """Problems found for one Python version (empty: every pin resolved to a wheel)."""
    reqs = [f"{k}=={v}" for k, v in sorted(pins.items())]
    rc, out, data = pip_dry_run(reqs, python, arch)
    if rc != 0:
        missing = [r for r in reqs if pip_dry_run([r], python, arch, no_deps=True)[0] != 0]
        if missing:
            return [
                f"CPython {python} linux {arch}: no wheel for {r} (manylinux_2_17 .. 2_28)" for r in missing
            ]
        tail = "\n    ".join(out.strip().splitlines()[-6:])
        return [f"CPython {python} linux {arch}: the pins do not resolve together:\n    {tail}"]
    problems = []
    for item in data.get("install", []):
        name, version = canonical(item["metadata"]["name"]), item["metadata"]["version"]
        url = item.get("download_info", {}).get("url", "")
        if not url.endswith(".whl"):
            problems.append(f"CPython {python} linux {arch}: {name}=={version} is not a wheel ({url})")
        if pins.get(name) != version:
            problems.append(
                f"CPython {python} linux {arch}: {name}=={version} is needed but not pinned in the "
                "constraints file (regenerate it: deploy/make-constraints.py)"
            )
    return problems


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--constraints", type=Path, default=DEFAULT_CONSTRAINTS)
    ap.add_argument("--python", nargs="+", default=["3.11", "3.12"], help="CPython versions (3.11 3.12)")
    ap.add_argument("--arch", default="aarch64", help="CPU architecture of the wheels (aarch64)")
    args = ap.parse_args(argv)
    try:
        pins = read_pins(args.constraints)
    except (OSError, ValueError) as exc:
        print(f"check-wheels: error: {exc}", file=sys.stderr)
        return 2
    if not all(re.fullmatch(r"3\.\d+", v) for v in args.python) or not re.fullmatch(r"\w+", args.arch):
        msg = f"--python {args.python} / --arch {args.arch}: like 3.12 / aarch64"
        print(f"check-wheels: error: {msg}", file=sys.stderr)
        return 2
    problems: list[str] = []
    for py in args.python:
        found = check(pins, py, args.arch)
        status = "ok" if not found else f"{len(found)} problem(s)"
        print(f"check-wheels: CPython {py} linux {args.arch}: {len(pins)} pins: {status}")
        problems += found
    for p in problems:
        print(f"check-wheels: {p}", file=sys.stderr)
    return 1 if problems else 0


if __name__ == "__main__":
    sys.exit(main())
