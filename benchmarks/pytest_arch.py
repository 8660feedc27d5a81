"""pytest plugin: every Simulator a test builds without naming an arch runs on MIXERLAB_TEST_ARCH
(one of mixerlab.settings.config.ARCHES: cpu, cuda, vulkan, metal), as `numerics.arch` would set it.
Unset, it changes nothing. benchmarks/gpu_check.sh loads it: PYTHONPATH=benchmarks pytest -p pytest_arch.
"""
import os

import pytest

ARCH = os.environ.get("MIXERLAB_TEST_ARCH", "")


def pytest_configure(config) -> None:
    if not ARCH:
        return
    from mixerlab.engine.simulator import Simulator
    from mixerlab.settings.config import ARCHES

    if ARCH not in ARCHES:
        raise pytest.UsageError(f"MIXERLAB_TEST_ARCH={ARCH!r}: allowed {', '.join(ARCHES)}")
    build = Simulator.__init__

    def on_arch(self, scene_or_config, *, arch=None, **kwargs):
        build(self, scene_or_config, arch=arch or ARCH, **kwargs)

    Simulator.__init__ = on_arch


def pytest_report_header(config) -> str:
    return f"Simulators on arch {ARCH} (MIXERLAB_TEST_ARCH)" if ARCH else "Simulators on their default arch"
