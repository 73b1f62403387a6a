"""Behaviour check for refactors (issue 16): are this checkout's outputs byte for
byte those of a reference run?

    python benchmarks/same_outputs.py jobs REF_RUN SCENE OUT     # render side, no Blender
    python benchmarks/same_outputs.py files REF_RUN NEW_RUN      # any two run folders

``jobs`` writes the render jobs, design.toml, plan.json and RUN/truth of SCENE
into OUT with ``--truth-only`` (nothing is rendered), then compares every file
that REF_RUN also has (the jobs' ``run_dir`` key, the only path inside them, is
set to REF_RUN's before comparing).  ``files`` compares every file below
NEW_RUN that REF_RUN also has, except renders and stage marks.  Prints one line
per differing or missing file and a count; exit status 1 when any differs.
"""
from __future__ import annotations

import json
import sys
from pathlib import Path

SKIP = ("renders", ".stages", "scene.blend")


def compare(ref: Path, new: Path, rewrite_run_dir: bool = False) -> int:
    n_same = n_diff = 0
    for f in sorted(p for p in new.rglob("*") if p.is_file()):
        rel = f.relative_to(new)
        if rel.parts[0] in SKIP:
            continue
        r = ref / rel
        if not r.exists():
            print(f"only in {new}: {rel}")
            n_diff += 1
            continue
        a, b = r.read_bytes(), f.read_bytes()
        if rewrite_run_dir and rel.parts[0] == "jobs":
            job = json.loads(b)
            job["run_dir"] = json.loads(a)["run_dir"]
            b = (json.dumps(job, indent=1) + "\n").encode()
        if a == b:
            n_same += 1
        else:
            print(f"differs: {rel}")
            n_diff += 1
    print(f"{n_same} files identical, {n_diff} differ or are missing")
    return 1 if n_diff else 0


def main() -> int:
    if len(sys.argv) == 5 and sys.argv[1] == "jobs":
        from pipeline.calib_jobs import render_calibration
        from pipeline.stage_render import render
        ref, scene, out = Path(sys.argv[2]), sys.argv[3], Path(sys.argv[4])
        render(scene, out, truth_only=True)
        render_calibration(scene, out, truth_only=True)
        return compare(ref, out, rewrite_run_dir=True)
    if len(sys.argv) == 4 and sys.argv[1] == "files":
        return compare(Path(sys.argv[2]), Path(sys.argv[3]))
    print(__doc__)
    return 2


if __name__ == "__main__":
    sys.exit(main())
