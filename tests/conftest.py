"""Shared fixtures: one small real render of the default scene, made once per session.
Helpers the tests share are in tests/helpers.py (imported from there, not from here)."""
from __future__ import annotations

from prs_mocap.common.blas import pin_blas_threads

pin_blas_threads()     # as `prs-mocap` does, before numpy loads: in-process results equal the command's

from pathlib import Path  # noqa: E402

import pytest  # noqa: E402
from hypothesis import settings  # noqa: E402

# the same examples on every run: a CI failure must be reproducible, not luck
settings.register_profile("deterministic", derandomize=True, print_blob=True)
settings.load_profile("deterministic")

from tests.helpers import CHAIN_CAPTURES, prs_mocap  # noqa: E402


@pytest.fixture(scope="session")
def rendered_run(tmp_path_factory) -> Path:
    """RUN with a few captures of scenes/vandriel2009.toml rendered by the bpy module, all 8 cameras."""
    run = tmp_path_factory.mktemp("chain") / "run"
    p = prs_mocap("render", "scenes/vandriel2009.toml", "--out", str(run), "--captures", CHAIN_CAPTURES,
                  check=False)
    assert p.returncode == 0, p.stdout[-2000:] + p.stderr[-2000:]
    return run


# a test that neither renders nor starts Blender: seconds on a quiet machine, but a module
# fixture (a synthetic wand calibration, an ML fit) took > 300 s at load 18 on 2 cores
FAST_TIMEOUT_S = 900


def pytest_collection_modifyitems(config, items):
    """Every test without the render marker (and without its own timeout) gets
    FAST_TIMEOUT_S; the render tests keep pyproject's ``timeout``."""
    for item in items:
        if item.get_closest_marker("render") is None and item.get_closest_marker("timeout") is None:
            item.add_marker(pytest.mark.timeout(FAST_TIMEOUT_S))
