"""Behaviour check for refactors: are this checkout's outputs byte for byte those of a
reference run?

    .venv/bin/python tools/same_outputs.py jobs REF_RUN SCENE OUT     # render side, no Blender
    .venv/bin/python tools/same_outputs.py files REF_RUN NEW_RUN      # any two run folders

``jobs`` writes the render jobs, design.toml, plan.json and RUN/truth of SCENE
into OUT with ``--truth-only`` (nothing is rendered), then compares every file
that REF_RUN also has (the jobs' ``run_dir`` key, the only path inside them, is
set to REF_RUN's before comparing).  ``files`` compares every file below
NEW_RUN that REF_RUN also has, except renders and stage marks.  Prints one line
per differing or missing file (for JSON: the largest absolute and relative
difference of its numbers, and whether keys, lengths and strings agree) and a
count; exit status 1 when any differs.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

SKIP = ("renders", ".stages", "scene.blend")


def _numbers_diff(a, b, path="") -> tuple[float, float, list[str]]:
    """(max |a - b|, max |a - b| / max(|a|, 1e-300), structural differences) of two parsed
    JSON values: the same keys, lengths, strings and bools, numbers compared."""
    if isinstance(a, bool) or isinstance(b, bool) or isinstance(a, str) or a is None:
        return 0.0, 0.0, ([] if a == b else [f"{path}: {a!r} != {b!r}"])
    if isinstance(a, (int, float)) and isinstance(b, (int, float)):
        d = abs(a - b)
        return d, (d / max(abs(a), 1e-300) if d else 0.0), []
    if isinstance(a, dict) and isinstance(b, dict):
        if list(a) != list(b):
            return 0.0, 0.0, [f"{path}: keys differ"]
        parts = [_numbers_diff(a[k], b[k], f"{path}.{k}") for k in a]
    elif isinstance(a, list) and isinstance(b, list):
        if len(a) != len(b):
            return 0.0, 0.0, [f"{path}: length {len(a)} != {len(b)}"]
        parts = [_numbers_diff(x, y, f"{path}[{i}]") for i, (x, y) in enumerate(zip(a, b))]
    else:
        return 0.0, 0.0, [f"{path}: type {type(a).__name__} != {type(b).__name__}"]
    return (
        max((p[0] for p in parts), default=0.0),
        max((p[1] for p in parts), default=0.0),
        [s for p in parts for s in p[2]],
    )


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
            continue
        n_diff += 1
        if f.suffix == ".json":
            try:
                da, dr, struct = _numbers_diff(json.loads(a), json.loads(b))
            except ValueError:
                print(f"differs: {rel}")
                continue
            what = (
                f"; {len(struct)} structural, first {struct[0]}" if struct else "; same structure"
            )
            print(f"differs: {rel} (numbers: max abs {da:.3g}, max rel {dr:.3g}{what})")
        else:
            print(f"differs: {rel}")
    print(f"{n_same} files identical, {n_diff} differ or are missing")
    return 1 if n_diff else 0


def main() -> int:
    if len(sys.argv) == 5 and sys.argv[1] == "jobs":
        from prs_mocap.lab.calibration_jobs import render_calibration
        from prs_mocap.stages.render import render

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
