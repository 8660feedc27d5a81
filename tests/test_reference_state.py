"""The smoke preset's final state against a stored reference, bit for bit.

The reference (tests/data/smoke_final_state.npz) was written by this test's `write_reference` at
commit f7ceee9, before the package was restructured; moving code must not move a bit. A change
that is meant to change trajectories regenerates it: `python tests/test_reference_state.py`.
"""
import subprocess
import sys
from pathlib import Path

import numpy as np

from mixerlab.io import load_checkpoint

REFERENCE = Path(__file__).resolve().parent / "data" / "smoke_final_state.npz"
SMOKE = Path(__file__).resolve().parent.parent / "presets" / "smoke.toml"
FIELDS = ("x", "v", "omega", "xi", "ids", "labels")


def final_state(out: Path) -> dict[str, np.ndarray]:
    """Run the smoke preset in a fresh process (no bed cache) and read its last checkpoint."""
    run = out / "smoke.h5"
    subprocess.run([sys.executable, "-m", "mixerlab.cli", "run", str(SMOKE), "--out", str(run), "--quiet",
                    "--no-bed-cache", "--set", "numerics.threads=1"], check=True, timeout=300)
    arrays, _ = load_checkpoint(run.with_suffix(".ckpt.h5"))
    return {name: arrays[name] for name in FIELDS}


def test_smoke_final_state_is_the_stored_reference(tmp_path):
    want = np.load(REFERENCE)
    got = final_state(tmp_path)
    for name in FIELDS:
        assert got[name].dtype == want[name].dtype and got[name].shape == want[name].shape, name
        assert got[name].tobytes() == want[name].tobytes(), name


def write_reference() -> None:
    import tempfile

    with tempfile.TemporaryDirectory() as tmp:
        np.savez(REFERENCE, **final_state(Path(tmp)))


if __name__ == "__main__":
    write_reference()
