"""deploy/Containerfile parsed (no container engine here): multi-stage, non-root, no build tools
in the final stage, the service as entry point."""

from __future__ import annotations

import re
import shlex

from tests.deploy.conftest import DEPLOY, REPO

CONTAINERFILE = DEPLOY / "Containerfile"
BUILD_TOOLS = re.compile(r"\b(gcc|g\+\+|build-essential|make|clang|cmake|gfortran)\b")


def _instructions() -> list[tuple[str, str]]:
    """(INSTRUCTION, arguments) with line continuations joined and comments dropped."""
    out: list[tuple[str, str]] = []
    buf = ""
    for raw in CONTAINERFILE.read_text().splitlines():
        line = raw.strip()
        if not buf and (not line or line.startswith("#")):
            continue
        if line.endswith("\\"):
            buf += line[:-1] + " "
            continue
        buf += line
        word, _, rest = buf.partition(" ")
        out.append((word.upper(), rest.strip()))
        buf = ""
    assert not buf, "dangling line continuation"
    return out


def _stages() -> list[list[tuple[str, str]]]:
    stages: list[list[tuple[str, str]]] = []
    for ins in _instructions():
        if ins[0] == "FROM":
            stages.append([])
        if stages:
            stages[-1].append(ins)
    return stages


def test_instructions_are_known() -> None:
    known = {"ARG", "FROM", "RUN", "WORKDIR", "COPY", "ENV", "USER", "EXPOSE", "ENTRYPOINT", "CMD"}
    assert {w for w, _ in _instructions()} <= known


def test_multi_stage_with_named_build_stage() -> None:
    stages = _stages()
    assert len(stages) >= 2
    froms = [s[0][1].split() for s in stages]
    assert all(len(f) == 3 and f[1].upper() == "AS" for f in froms)
    names = [f[2] for f in froms]
    final = stages[-1]
    copies_from = [a for w, a in final if w == "COPY" and a.startswith("--from=")]
    assert copies_from and all(c.split()[0].split("=", 1)[1] in names[:-1] for c in copies_from)


def test_build_tools_only_in_build_stage() -> None:
    stages = _stages()
    assert any(BUILD_TOOLS.search(a) for w, a in stages[0] if w == "RUN")  # it really builds there
    for w, a in stages[-1]:
        if w in ("RUN", "COPY", "ENV"):
            assert not BUILD_TOOLS.search(a), f"build tool in the final stage: {w} {a}"
            assert "apt-get install" not in a


def test_final_stage_runs_as_non_root_user_it_creates() -> None:
    final = _stages()[-1]
    users = [a for w, a in final if w == "USER"]
    assert users, "no USER in the final stage"
    user = users[-1].split(":")[0]
    assert user not in ("root", "0")
    created = " ".join(a for w, a in final if w == "RUN")
    assert "useradd" in created and user in created
    # USER comes after the last RUN: nothing of the image is written as root after it
    idx_user = max(i for i, (w, _) in enumerate(final) if w == "USER")
    assert all(w != "RUN" for w, _ in final[idx_user:])


def test_entrypoint_is_the_service() -> None:
    final = _stages()[-1]
    entry = [a for w, a in final if w == "ENTRYPOINT"][-1]
    cmd = [a for w, a in final if w == "CMD"][-1]
    import json

    assert json.loads(entry) == ["/opt/avc-lander/venv/bin/avc-lander"]
    assert json.loads(cmd) == ["run", "--config", "/etc/avc-lander/config.toml"]


def test_copied_sources_exist() -> None:
    for w, a in _instructions():
        if w == "COPY" and not a.startswith("--from="):
            *srcs, _dest = shlex.split(a)
            for s in srcs:
                assert (REPO / s).exists(), s


def test_builds_at_the_constrained_versions_for_both_architectures() -> None:
    """The wheels are built with deploy/constraints.txt (whose aarch64 wheels the check proves),
    and the header documents the two-architecture build."""
    build = _stages()[0]
    wheel = [a for w, a in build if w == "RUN" and "pip wheel" in a]
    assert wheel and "-c deploy/constraints.txt" in wheel[0]
    assert any(w == "COPY" and "deploy/constraints.txt" in a for w, a in build)
    text = CONTAINERFILE.read_text()
    assert "--platform linux/amd64,linux/arm64" in text
    base = [a for w, a in _instructions() if w == "ARG" and a.startswith("PYTHON_IMAGE=")]
    assert base and "python:3.1" in base[0]  # the official image: published for amd64 and arm64
