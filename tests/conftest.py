"""Shared fixtures: the matplotlib figures a test makes, kept so that it can check what they draw."""
import os
from pathlib import Path

import pytest
from matplotlib.figure import Figure


def capture_figures(monkeypatch) -> dict:
    """From now on, every Figure saved (Figure.savefig, which pyplot's savefig calls too) is also kept,
    open, in the returned dict under its file's name."""
    saved = {}
    savefig = Figure.savefig

    def keep(fig, fname, *args, **kwargs):
        saved[Path(fname).name] = fig
        return savefig(fig, fname, *args, **kwargs)

    monkeypatch.setattr(Figure, "savefig", keep)
    return saved


@pytest.fixture
def drawn(monkeypatch) -> dict:
    """File name -> Figure of every figure the test saves."""
    return capture_figures(monkeypatch)


@pytest.fixture(scope="module")
def drawn_in_module() -> dict:
    """File name -> Figure of every figure saved by the module's tests and fixtures that ask for it."""
    with pytest.MonkeyPatch.context() as monkeypatch:
        yield capture_figures(monkeypatch)


CORES = os.sched_getaffinity(0) if hasattr(os, "sched_setaffinity") else None  # before any pinning


def pytest_configure(config):
    """Under pytest-xdist with no more workers than cores, each worker runs on a core of its own, so
    a worker's Taichi (numerics.threads = 0: the cores it may use, engine/runtime.py) and the
    processes it starts do not contend with the other workers' for the same cores."""
    worker = os.environ.get("PYTEST_XDIST_WORKER", "")
    count = int(os.environ.get("PYTEST_XDIST_WORKER_COUNT", "0"))
    if not worker.startswith("gw") or CORES is None:
        return
    cores = sorted(CORES)
    if count <= len(cores):
        os.sched_setaffinity(0, {cores[int(worker[2:])]})


@pytest.fixture(scope="module", autouse=True)
def every_core_for_browser_modules(request):
    """A module of `browser` tests runs on every core, not on its worker's one: chromium draws in
    software WebGL, and on one core with the lab beside it a page took 2-3x longer."""
    if CORES is None or request.node.get_closest_marker("browser") is None:
        yield
        return
    pinned = os.sched_getaffinity(0)
    os.sched_setaffinity(0, CORES)
    yield
    os.sched_setaffinity(0, pinned)
