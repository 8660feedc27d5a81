"""Shared fixtures: the matplotlib figures a test makes, kept so that it can check what they draw."""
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
