"""Dask is the extra `mixerlab[sweep]`: without it every other command works, and the two that need it
(`sweep`, and `bench accuracy`, which runs sweeps) say in one line what to install, with exit code 2."""
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent

# dask (and distributed) hidden: `import dask` raises ImportError, as in an install without the extra
WITHOUT_DASK = """
import sys
sys.modules["dask"] = sys.modules["distributed"] = None
from mixerlab.cli import main
sys.exit(main(sys.argv[1:]))
"""


def _mixerlab_without_dask(*argv) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-c", WITHOUT_DASK, *argv], cwd=ROOT, capture_output=True, text=True,
                          timeout=120)


@pytest.mark.parametrize("argv, command", [(["sweep", "presets/sweeps/smoke-dt.toml"], "sweep"),
                                           (["bench", "accuracy", "--quick"], "bench")])
def test_a_command_that_needs_dask_says_what_to_install(argv, command, tmp_path):
    done = _mixerlab_without_dask(*argv, "--out", str(tmp_path / "out"))
    assert (done.returncode, done.stderr) == (2, f"mixerlab {command}: needs Dask: pip install 'mixerlab[sweep]'\n")
    assert done.stdout == "" and list(tmp_path.iterdir()) == []  # nothing written


def test_the_help_and_the_other_commands_need_no_dask():
    script = WITHOUT_DASK.replace("sys.exit(main(sys.argv[1:]))", """
import contextlib, io
for argv in (["sweep", "--help"], ["bench", "--help"], ["run", "--help"], ["status", "presets", "--json"]):
    with contextlib.redirect_stdout(io.StringIO()):
        print(argv[0], main(argv), file=sys.stderr)
""")
    done = subprocess.run([sys.executable, "-c", script], cwd=ROOT, capture_output=True, text=True, timeout=120)
    lines = done.stderr.split("\n")
    assert lines[:3] == ["sweep 0", "bench 0", "run 0"] and lines[-2].startswith("status "), done.stderr
    assert "Traceback" not in done.stderr and "dask" not in done.stderr.lower(), done.stderr  # status ran its course
