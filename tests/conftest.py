"""Shared fixtures: one small real render of the default scene, made once per run.
Helpers the tests share are in tests/helpers.py (imported from there, not from here).

`make test` runs the suite on two pytest-xdist workers (``-n 2 --dist loadgroup
--no-loadscope-reorder``); :func:`pytest_collection_modifyitems` groups the tests so
that every module or session fixture is made once, and orders the groups longest first."""
from __future__ import annotations

from prs_mocap.common.blas import pin_blas_threads

pin_blas_threads()     # as `prs-mocap` does, before numpy loads: in-process results equal the command's

import fcntl  # noqa: E402
import re  # noqa: E402
import shutil  # noqa: E402
from collections.abc import Callable  # noqa: E402
from pathlib import Path  # noqa: E402

import pytest  # noqa: E402
from hypothesis import settings  # noqa: E402

# the same examples on every run: a CI failure must be reproducible, not luck
settings.register_profile("deterministic", derandomize=True, print_blob=True)
settings.load_profile("deterministic")

from tests.helpers import CHAIN_CAPTURES, ROOT, prs_mocap  # noqa: E402

STUDY_TINY = str(ROOT / "tests" / "data" / "study_tiny.toml")


def made_once(request, tmp_path_factory, name: str, make: Callable[[Path], None]) -> Path:
    """A folder ``name`` that ``make(folder)`` fills once for the whole test run: on
    pytest-xdist workers, the first worker to ask makes it under the run's shared
    temporary root while the others wait on a lock, then all use the same folder (a
    failed make leaves nothing, so the next worker to ask tries again and fails the
    same way).  Without xdist, a folder of this session's own."""
    workerinput = getattr(request.config, "workerinput", None)     # set on an xdist worker
    if workerinput is None:
        folder = tmp_path_factory.mktemp(name) / name
        make(folder)
        return folder
    root = tmp_path_factory.getbasetemp().parent      # pytest-of-USER/pytest-N, every worker's parent
    folder, done = root / name, root / f"{name}.done"
    run = workerinput["testrunuid"]                   # a --basetemp reused by an earlier run: made again
    with open(root / f"{name}.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        if not (done.exists() and done.read_text() == run):
            shutil.rmtree(folder, ignore_errors=True)
            make(folder)
            done.write_text(run)
    return folder


@pytest.fixture(scope="session")
def rendered_run(request, tmp_path_factory) -> Path:
    """RUN with a few captures of scenes/vandriel2009.toml rendered by the bpy module, all 8 cameras."""
    def make(run: Path) -> None:
        p = prs_mocap("render", "scenes/vandriel2009.toml", "--out", str(run), "--captures",
                      CHAIN_CAPTURES, check=False)
        assert p.returncode == 0, p.stdout[-2000:] + p.stderr[-2000:]
    return made_once(request, tmp_path_factory, "rendered_run", make)


@pytest.fixture(scope="session")
def tiny_study(request, tmp_path_factory) -> Path:
    """STUDY of `prs-mocap study tests/data/study_tiny.toml --draws 2` on its embedded
    LocalCluster (2 workers): the reference of tests/test_study.py and
    tests/test_study_cluster.py, which only read it (a test that changes a study works
    on a copy)."""
    def make(out: Path) -> None:
        p = prs_mocap("study", STUDY_TINY, "--draws", "2", "--out", str(out), check=False)
        assert p.returncode == 0, p.stdout[-2000:] + p.stderr[-2000:]
    return made_once(request, tmp_path_factory, "tiny_study", make)


# a test that neither renders nor starts Blender: seconds on a quiet machine, but a module
# fixture (a synthetic wand calibration, an ML fit) took > 300 s at load 18 on 2 cores
FAST_TIMEOUT_S = 900

# session fixtures that made_once shares between the xdist workers: the tests using them
# need not share a worker
ACROSS_WORKERS = {"rendered_run", "tiny_study"}

# The modules by the time their tests take, longest first (`pytest --durations=0`, setup
# included): their groups are handed to the workers first, so that the last group to
# start is a short one.  A module not listed comes after these, in collection order.
# The second is one that does not need the first's tiny_study: the other worker renders
# it meanwhile instead of waiting on its lock.
LONGEST_FIRST = [
    "test_study_cluster", "test_chain_as_built", "test_study", "test_camera_calibration",
    "test_experiment", "test_chain_end_to_end", "test_camera_covariance",
    "test_render_default_scene", "test_blender_render", "test_report", "test_lens_render",
    "test_calibration_plan", "test_run_directory_fuzz", "test_reach",
    "test_reconstruction_chain", "test_camera_term", "test_render_parallel",
]


def _fixture_instances(item: pytest.Item) -> list[tuple[str, str, str]]:
    """(scope node, fixture, parameter) of every module, class, package or session fixture
    of the project that ``item`` uses (pytest's and the plugins' own are left out: they
    are cheap, and tmp_path_factory is one per worker anyway)."""
    params = item.callspec.params if hasattr(item, "callspec") else {}
    scope_node = {"module": pytest.Module, "class": pytest.Class, "package": pytest.Package}
    out = []
    for name, defs in item._fixtureinfo.name2fixturedefs.items():
        fd = defs[-1]           # the definition that applies to item (the closest override)
        if fd.scope == "function" or not fd.baseid or name in ACROSS_WORKERS:
            continue
        node = item.getparent(scope_node[fd.scope]) if fd.scope in scope_node else None
        out.append((node.nodeid if node else "", name, str(params.get(name, ""))))
    return out


def _xdist_groups(items: list[pytest.Item]) -> dict[int, str]:
    """{item index: group name}: the tests that share a fixture instance (transitively)
    form one group, which pytest-xdist's loadgroup runs on one worker, so the fixture is
    made once.  Names are stable across workers (they come from the collection)."""
    parent = list(range(len(items)))

    def root(k: int) -> int:
        while parent[k] != k:
            parent[k] = parent[parent[k]]
            k = parent[k]
        return k

    first: dict[tuple[str, str, str], int] = {}
    for k, item in enumerate(items):
        for inst in _fixture_instances(item):
            parent[root(k)] = root(first.setdefault(inst, k))
    members: dict[int, list[int]] = {}
    for k in range(len(items)):
        members.setdefault(root(k), []).append(k)
    names = {}
    for ks in members.values():
        if len(ks) > 1:
            # xdist splits the group name off the node id at its last "@" and a "]"
            name = re.sub(r"[^A-Za-z0-9_.-]", "_", items[ks[0]].nodeid)
            names.update((k, name) for k in ks)
    return names


def _rank(item: pytest.Item) -> int:
    stem = item.path.stem
    return LONGEST_FIRST.index(stem) if stem in LONGEST_FIRST else len(LONGEST_FIRST)


@pytest.hookimpl(wrapper=True)
def pytest_collection_modifyitems(config, items):
    """Every test without the render marker (and without its own timeout) gets
    FAST_TIMEOUT_S; the render tests keep pyproject's ``timeout``.  The tests that share
    a fixture get one xdist_group (_xdist_groups), before xdist reads the markers.  Last
    (after pytest's own reordering by fixture and the -m/-k selection), the groups and
    the tests in none are ordered by LONGEST_FIRST, each group's tests contiguous and in
    collection order: xdist (--no-loadscope-reorder) hands them out in this order."""
    for item in items:
        if item.get_closest_marker("render") is None and item.get_closest_marker("timeout") is None:
            item.add_marker(pytest.mark.timeout(FAST_TIMEOUT_S))
    groups = _xdist_groups(items)
    for k, name in groups.items():
        items[k].add_marker(pytest.mark.xdist_group(name))
    yield
    unit = []
    for k, item in enumerate(items):
        mark = item.get_closest_marker("xdist_group")
        unit.append(mark.args[0] if mark else k)
    rank: dict = {}
    start: dict = {}
    for k, u in enumerate(unit):
        rank[u] = min(rank.get(u, len(LONGEST_FIRST)), _rank(items[k]))
        start.setdefault(u, k)
    order = sorted(range(len(items)), key=lambda k: (rank[unit[k]], start[unit[k]], k))
    items[:] = [items[k] for k in order]
