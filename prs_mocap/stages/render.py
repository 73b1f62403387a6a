"""`prs-mocap render`: write the render jobs and the truth, then render."""

from __future__ import annotations

import argparse
import fnmatch
import zlib
from pathlib import Path

from prs_mocap.common.atomic import write_text_atomic
from prs_mocap.common.errors import UsageError
from prs_mocap.common.rundir import RunDir
from prs_mocap.rig.design import Design, design_files
from prs_mocap.rig.scene import Scene, load_scene

from prs_mocap.lab.jobs import Lab, render_job
from prs_mocap.lab.render import run_jobs, write_parts
from prs_mocap.lab.truth_export import write_truth


def select(patterns: str | None, names: list[str], what: str) -> list[str]:
    """Names matching comma-separated ids or glob patterns (all when None)."""
    if not patterns:
        return list(names)
    out = []
    for pat in (p.strip() for p in patterns.split(",") if p.strip()):
        hit = [n for n in names if fnmatch.fnmatchcase(n, pat)]
        if not hit:
            raise UsageError(f"no {what} matches '{pat}' (known: {', '.join(names)})")
        out += [n for n in hit if n not in out]
    return out


def prepare_run(scene_path: str, run: Path) -> Scene:
    """Load the scene and copy it into RUN/scene.toml (refusing to mix two scenes in one run);
    write what its user knows, RUN/design.toml and RUN/plan.json (rig/design.py)."""
    scene = load_scene(scene_path)
    text = Path(scene_path).read_text()
    dest = RunDir(run).scene_toml
    if dest.exists() and dest.read_text() != text:
        raise UsageError(f"{run} already holds another scene ({dest}); use a new --out directory")
    run.mkdir(parents=True, exist_ok=True)
    if not dest.exists():
        write_text_atomic(dest, text)
    design = Design.from_scene(scene)
    toml, plan = design_files(scene, design.markers, design.captures)
    write_text_atomic(RunDir(run).design_toml, toml)
    write_text_atomic(RunDir(run).plan_json, plan)
    return scene


def render(
    scene_path: str,
    run: Path,
    captures: str | None = None,
    cameras: str | None = None,
    blender: str | None = None,
    samples: int | None = None,
    truth_only: bool = False,
) -> list[str]:
    """Render (or with truth_only just describe) the selected captures; returns the capture ids."""
    scene = prepare_run(scene_path, run)
    lab = Lab.from_scene(scene)
    ids = select(captures, [c.id for c in lab.all_captures()], "capture")
    cams = select(cameras, [c.name for c in scene.cameras.camera], "camera")
    write_truth(lab, run, ids, cams)
    job = render_job(lab, run, ids, cams, samples or scene.render.samples)
    job["write_truth"] = False  # RUN/truth comes from rig/ in float64 (Blender keeps float32)
    tag = (
        "all"
        if captures is None and cameras is None
        else f"{zlib.crc32((','.join(ids) + '|' + ','.join(cams)).encode()):08x}"
    )
    job_path = RunDir(run).job(f"render_{tag}")
    parts = write_parts(job_path, job)
    if not truth_only:
        run_jobs(parts, blender)
    return ids


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("render", help="render captures of SCENE into RUN")
    p.add_argument("scene")
    p.add_argument("--out", required=True, type=Path, help="run directory")
    p.add_argument("--captures", help="comma-separated capture ids or globs, e.g. 'phase1.*,mask'")
    p.add_argument("--cameras", help="comma-separated camera names or globs")
    p.add_argument("--blender", help="render with this Blender binary instead of the bpy module")
    p.add_argument(
        "--samples", type=int, help="Cycles samples (default: the scene's [render] samples)"
    )
    p.add_argument(
        "--truth-only", action="store_true", help="write jobs and RUN/truth, render nothing"
    )

    def _run(a: argparse.Namespace) -> int:
        if a.samples is not None and a.samples < 1:
            raise UsageError(f"--samples must be >= 1, got {a.samples}")
        ids = render(a.scene, a.out, a.captures, a.cameras, a.blender, a.samples, a.truth_only)
        print(f"{'described' if a.truth_only else 'rendered'} {len(ids)} captures into {a.out}")
        return 0

    p.set_defaults(func=_run)
