"""Run render jobs in a child process: the pinned bpy module or a Blender binary.

- bpy (default): ``<venv python> blender/render_job.py JOB.json``
- Blender: ``blender -b --factory-startup --python-exit-code 1 --python
  blender/render_job.py -- JOB.json`` (any Blender >= 3.4: ``--blender PATH``,
  or ``--blender blender`` for the one on PATH).

The child's progress lines are passed through; a failing child is a
RuntimeError naming the job file and the child's last error line.
"""
from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path
from typing import Callable

RENDER_JOB = Path(__file__).resolve().parent.parent / "blender" / "render_job.py"


def render_command(job_path: Path, blender: str | None = None) -> list[str]:
    """The argv that renders ``job_path`` with bpy (blender None) or a Blender binary."""
    if blender is None:
        return [sys.executable, str(RENDER_JOB), str(job_path)]
    exe = shutil.which(blender) if os.sep not in blender else blender
    if exe is None or not os.access(exe, os.X_OK):
        raise RuntimeError(f"Blender not found: '{blender}' (install Debian's 'blender' package or "
                           f"give --blender PATH to a Blender 3.4 or newer)")
    return [exe, "-b", "--factory-startup", "--python-exit-code", "1", "--python", str(RENDER_JOB),
            "--", str(job_path)]


def run_job(job_path: Path, blender: str | None = None,
            on_line: Callable[[str], None] | None = None) -> None:
    """Render one job; lines of the child's output go to ``on_line`` (default: stdout)."""
    cmd = render_command(job_path, blender)
    env = dict(os.environ)
    env.setdefault("PYTHONUNBUFFERED", "1")
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=env,
                            stdin=subprocess.DEVNULL)
    last_error = ""
    assert proc.stdout is not None
    for line in proc.stdout:
        line = line.rstrip("\n")
        if "error" in line.lower():
            last_error = line
        if on_line is not None:
            on_line(line)
        elif line.startswith("[") or "render_job" in line or "rror" in line:
            print(line, flush=True)
    code = proc.wait()
    if code != 0:
        raise RuntimeError(f"render job {job_path} failed (exit {code}): {last_error or 'see output above'}")
