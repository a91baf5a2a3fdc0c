"""matplotlib made unimportable in subprocesses: a ``sitecustomize`` on PYTHONPATH that refuses it
as if it were not installed and logs the asking process's command line. Shared by the install's
tests (``tests/deploy/test_no_matplotlib.py``) and the demo landing (``sitl_tests/conftest.py``)."""

from __future__ import annotations

import os
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent

BLOCKER = '''
import os, sys


class _NoMatplotlib:
    """Refuse matplotlib as if it were not installed; log the asking process's command line."""

    def find_spec(self, name, path=None, target=None):
        if name == "matplotlib" or name.startswith("matplotlib."):
            log = os.environ.get("AVC_TEST_MATPLOTLIB_LOG")
            if log:
                with open(log, "a") as fh:
                    fh.write(" ".join(sys.argv) + "\\n")
            raise ModuleNotFoundError(f"No module named {name!r} (made unimportable by the test)", name=name)
        return None


sys.meta_path.insert(0, _NoMatplotlib())
'''


def no_matplotlib_env(folder: Path) -> tuple[dict[str, str], Path]:
    """(environment for subprocesses without matplotlib, the log of who asked for it), the blocker
    written under ``folder``; the log exists only once something asked."""
    site = folder / "no-matplotlib"
    site.mkdir(parents=True)
    (site / "sitecustomize.py").write_text(BLOCKER)
    log = folder / "matplotlib-asked.log"
    pp = os.pathsep.join(p for p in (str(site), str(REPO), os.environ.get("PYTHONPATH", "")) if p)
    env = dict(os.environ, PYTHONPATH=pp, AVC_TEST_MATPLOTLIB_LOG=str(log), PYTHONUNBUFFERED="1")
    return env, log
