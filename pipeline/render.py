"""Run render jobs in a child process: the pinned bpy module or a Blender binary.

- bpy (default): ``<venv python> blender/render_job.py JOB.json``
- Blender: ``blender -b --factory-startup --python-exit-code 1 --python
  blender/render_job.py -- JOB.json`` (any Blender >= 3.4: ``--blender PATH``,
  or ``--blender blender`` for the one on PATH).

The child's progress lines are passed through.  Its exit code alone decides
success (render_job.py: 0 ok, 2 bad job, 3 output not writable, 1 other); a
failure is a RenderError naming the job file, the exit code and the child's
last error line.

Reliability (issue 17):

- Environment: a Blender built against the system Python (Debian's 3.4) takes
  its Python home from the first ``python3.X`` on PATH, so a venv, pyenv or
  conda Python first on PATH hides the system numpy.  The Blender child gets
  :func:`blender_env`: the folder of the Blender binary and the system folders
  first on PATH, and no variables of a foreign Python (PYTHONHOME, PYTHONPATH,
  VIRTUAL_ENV, ...).  A Blender with its own bundled Python ignores PATH.
- Signals: the child runs in its own session (process group), so Ctrl-C in a
  terminal reaches only ``prs-mocap``, which then stops the whole group
  (SIGTERM, SIGKILL after a grace period), removes the child's partial files
  (hidden ``.*tmp<pid>*`` temp files) and raises RenderInterrupted.  On Linux
  the child also gets SIGTERM if ``prs-mocap`` itself dies (PR_SET_PDEATHSIG).
  Finished images are final (written atomically), so a rerun resumes.
"""
from __future__ import annotations

import collections
import ctypes
import json
import os
import re
import shutil
import signal
import subprocess
import sys
import threading
from pathlib import Path
from typing import Callable

from common.errors import RenderError, RenderInterrupted

RENDER_JOB = Path(__file__).resolve().parent.parent / "blender" / "render_job.py"
GRACE_S = 10.0                 # SIGTERM -> SIGKILL: Blender stops within a sample loop
# variables of a foreign Python that would steer the embedded one
_FOREIGN_PYTHON_VARS = ("PYTHONHOME", "PYTHONPATH", "PYTHONEXECUTABLE", "PYTHONSTARTUP", "PYTHONUSERBASE",
                        "PYTHONSAFEPATH", "VIRTUAL_ENV", "CONDA_PREFIX", "CONDA_DEFAULT_ENV", "__PYVENV_LAUNCHER__",
                        "PYENV_VERSION")
_SYSTEM_BIN = ("/usr/local/bin", "/usr/bin", "/bin")


def render_command(job_path: Path, blender: str | None = None) -> list[str]:
    """The argv that renders ``job_path`` with bpy (blender None) or a Blender binary."""
    if blender is None:
        return [sys.executable, str(RENDER_JOB), str(job_path)]
    exe = shutil.which(blender) if os.sep not in blender else blender
    if exe is None or not os.access(exe, os.X_OK):
        raise RenderError(f"Blender not found: '{blender}' (install Debian's 'blender' package or "
                          f"give --blender PATH to a Blender 3.4 or newer)")
    return [exe, "-b", "--factory-startup", "--python-exit-code", "1", "--python", str(RENDER_JOB),
            "--", str(job_path)]


def blender_env(exe: str, environ: dict[str, str] | None = None) -> dict[str, str]:
    """The environment of a Blender binary child: no foreign Python variables, and
    PATH led by the Blender binary's own folder (a distribution's Blender sits
    beside the Python it was built against) and the system folders."""
    env = {k: v for k, v in (os.environ if environ is None else environ).items() if k not in _FOREIGN_PYTHON_VARS}
    first = [os.path.dirname(os.path.realpath(exe)), *_SYSTEM_BIN]
    rest = [p for p in env.get("PATH", "").split(os.pathsep) if p]
    env["PATH"] = os.pathsep.join(dict.fromkeys(first + rest))     # ordered, without repeats
    return env


def _child_env(cmd: list[str], blender: str | None) -> dict[str, str]:
    env = blender_env(cmd[0]) if blender is not None else dict(os.environ)
    env["PYTHONUNBUFFERED"] = "1"
    return env


def _die_with_parent() -> None:
    """In the child before exec (Linux): SIGTERM when the parent dies, even by SIGKILL."""
    try:
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGTERM)     # PR_SET_PDEATHSIG
    except OSError:
        pass


def _stop_group(proc: subprocess.Popen, grace_s: float = GRACE_S) -> None:
    """SIGTERM the child's process group, SIGKILL it if still alive after grace_s; reap the child."""
    for sig, wait_s in ((signal.SIGTERM, grace_s), (signal.SIGKILL, None)):
        try:
            os.killpg(proc.pid, sig)
        except ProcessLookupError:
            break
        try:
            proc.wait(timeout=wait_s)
            # the leader is gone; make sure nothing else of its group is left
            try:
                os.killpg(proc.pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
            break
        except subprocess.TimeoutExpired:
            continue
    proc.wait()


def remove_partial_files(job_path: Path, pid: int) -> list[Path]:
    """Delete the hidden temp files a killed render child ``pid`` left under the job's
    run directory (render_job.py names them ``.<name>.tmp<pid>...`` or ``.tmp<pid>.<name>``)."""
    try:
        run_dir = Path(json.loads(Path(job_path).read_text())["run_dir"])
    except (OSError, ValueError, KeyError, TypeError):
        return []
    pat = re.compile(rf"^\..*tmp{pid}(\.|$)")
    gone = []
    for sub in ("renders", "truth", ""):
        root = run_dir / sub
        if not root.is_dir():
            continue
        walker = os.walk(root) if sub else [(str(root), [], os.listdir(root))]
        for dp, _, fns in walker:
            for fn in fns:
                if pat.match(fn):
                    p = Path(dp) / fn
                    p.unlink(missing_ok=True)
                    gone.append(p)
    return gone


class _Signals:
    """While active (main thread only): SIGINT/SIGTERM stop the child's group instead
    of killing the parent mid-read; the signal is remembered and re-raised after."""

    def __init__(self, proc: subprocess.Popen):
        self.proc, self.signum, self.old = proc, None, {}

    def __enter__(self):
        if threading.current_thread() is threading.main_thread():
            for s in (signal.SIGINT, signal.SIGTERM):
                self.old[s] = signal.signal(s, self._handle)
        return self

    def _handle(self, signum, _frame):
        if self.signum is None:
            self.signum = signum
            try:
                os.killpg(self.proc.pid, signal.SIGTERM)
            except ProcessLookupError:
                pass

    def __exit__(self, *exc):
        for s, h in self.old.items():
            signal.signal(s, h)
        return False


def run_job(job_path: Path, blender: str | None = None,
            on_line: Callable[[str], None] | None = None) -> None:
    """Render one job; lines of the child's output go to ``on_line`` (default: stdout).

    Raises RenderError if the child exits non-zero, RenderInterrupted (after
    stopping the child and removing its partial files) on SIGINT/SIGTERM."""
    cmd = render_command(job_path, blender)
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, errors="replace",
                            env=_child_env(cmd, blender), stdin=subprocess.DEVNULL, start_new_session=True,
                            preexec_fn=_die_with_parent if sys.platform.startswith("linux") else None)
    tail: collections.deque[str] = collections.deque(maxlen=40)     # for the message only, never the verdict
    with _Signals(proc) as sig:
        try:
            assert proc.stdout is not None
            for line in proc.stdout:
                line = line.rstrip("\n")
                tail.append(line)
                if on_line is not None:
                    on_line(line)
                elif line.startswith("[") or "render_job" in line or "rror" in line:
                    print(line, flush=True)
        except BaseException:
            _stop_group(proc)
            remove_partial_files(job_path, proc.pid)
            raise
        if sig.signum is not None:
            _stop_group(proc)
        code = proc.wait()
    if sig.signum is not None:
        gone = remove_partial_files(job_path, proc.pid)
        name = signal.Signals(sig.signum).name
        raise RenderInterrupted(f"render job {job_path} stopped by {name}: Blender child {proc.pid} ended, "
                                f"{len(gone)} partial files removed; rerun the same command to resume", sig.signum)
    if code != 0:
        remove_partial_files(job_path, proc.pid)
        hint = next((ln for ln in reversed(tail) if "error" in ln.lower()), "") or next(
            (ln for ln in reversed(tail) if ln.strip()), "")
        raise RenderError(f"render job {job_path} failed (exit {code}): {hint or 'no output'}")
