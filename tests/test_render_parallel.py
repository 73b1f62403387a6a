"""Several Blender children at once (lab/render.py split_job, run_jobs): the
same images as one child, every image rendered once, a failing child stops the rest."""
from __future__ import annotations

import hashlib
import json
from pathlib import Path

import pytest

import prs_mocap.lab.render as render
from prs_mocap.common.errors import RenderError
from prs_mocap.stages.render import render as render_captures

pytestmark = pytest.mark.render      # starts Blender children

SCENE = "tests/data/mini.toml"


def _hashes(run: Path) -> dict[str, str]:
    return {str(p.relative_to(run)): hashlib.sha1(p.read_bytes()).hexdigest()
            for p in sorted((run / "renders").rglob("*.exr"))}


def _job(n: int, blend: str | None = "scene.blend") -> dict:
    return {"captures": [{"id": f"c{k}", "frame": k, "cameras": ["cam1", "cam2"]} for k in range(n)],
            "blend_file": blend, "samples": 8}


def test_split_job_covers_every_capture_once():
    job = _job(7)
    parts = render.split_job(job, 3)
    renders = parts[:3]
    assert [p["blend_file"] for p in renders] == [None] * 3
    ids = [c["id"] for p in renders for c in p["captures"]]
    assert sorted(ids) == sorted(c["id"] for c in job["captures"]) and len(ids) == len(set(ids))
    assert [c["id"] for c in renders[1]["captures"]] == ["c1", "c4"]          # interleaved
    blend = parts[3]             # keyframes every capture, renders nothing, writes no visibility
    assert blend["blend_file"] == "scene.blend" and blend["write_visibility"] is False
    assert [c["id"] for c in blend["captures"]] == [c["id"] for c in job["captures"]]
    assert all(c["cameras"] == [] for c in blend["captures"])
    assert render.split_job(job, 1) == [job]
    assert len(render.split_job(_job(2, blend=None), 8)) == 2        # never more parts than captures, no blend job
    assert job == _job(7)                                            # the job itself is not changed


def _render_with(children: int, run: Path) -> None:
    """Three captures x two cameras of SCENE into run, with that many Blender children."""
    auto = render.render_processes
    render.render_processes = lambda: children
    try:
        render_captures(SCENE, run, captures="phase1.1,phase1.2,mask", cameras="cam1,cam2")
    finally:
        render.render_processes = auto


@pytest.fixture(scope="module")
def one_child(tmp_path_factory) -> dict[str, str]:
    run = tmp_path_factory.mktemp("one") / "run"
    _render_with(1, run)
    assert not list((run / "jobs").glob("*part*"))
    return _hashes(run)


def test_two_children_render_the_same_bytes(one_child, tmp_path):
    """Cycles seeds each image from (job seed, capture, camera) and a pixel's value
    does not depend on the thread count: the split must not change a byte."""
    run = tmp_path / "run"
    _render_with(2, run)
    assert len(list((run / "jobs").glob("*.part*of2.json"))) == 2 and len(list((run / "jobs").glob("*.blend.json"))) == 1
    assert _hashes(run) == one_child and len(one_child) == 6
    assert (run / "scene.blend").exists()
    assert not [q for q in run.rglob(".*") if "tmp" in q.name]


def test_a_failing_child_stops_the_others(tmp_path, one_child):
    """A bad job among good ones: RenderError naming it, nothing partial left, no image of
    the good jobs half-written (each is final or absent)."""
    run = tmp_path / "run"
    # the job names both cameras so that ok.json is a valid job: only bad.json may fail
    # (a job lists only the cameras it renders; with cam1 alone ok.json was refused too,
    # and which refusal came first was a race)
    render_captures(SCENE, run, captures="phase1.1", cameras="cam1,cam2", truth_only=True)
    good = next(p for p in (run / "jobs").glob("render_*.json") if "part" not in p.name and "blend" not in p.name)
    job = json.loads(good.read_text())
    assert [c["name"] for c in job["cameras"]] == ["cam1", "cam2"]
    ok = tmp_path / "ok.json"
    ok.write_text(json.dumps(job))
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps(dict(job, samples=-3)))      # refused by blender/job.py: exit 2
    with pytest.raises(RenderError, match="bad.json"):
        render.run_jobs([bad, ok], parallel=2)
    assert not [q for q in run.rglob(".*") if "tmp" in q.name]
    for name, h in _hashes(run).items():      # whatever the good child finished is whole and final
        assert one_child[name] == h
