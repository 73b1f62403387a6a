"""Run render jobs in a child process: the pinned bpy module or a Blender binary.

- bpy (default): ``<venv python> blender/render_job.py JOB.json``
- Blender: ``blender -b --factory-startup --python-exit-code 1 --python
  blender/render_job.py -- JOB.json`` (any Blender >= 3.4: ``--blender PATH``,
  or ``--blender blender`` for the one on PATH).

The child's progress lines are passed through.  Its exit code alone decides
success (render_job.py: 0 ok, 2 bad job, 3 output not writable, 1 other); a
failure is a RenderError naming the job file, the exit code and the child's
last error line.

Reliability:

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
import importlib.util
import json
import os
import queue
import re
import shutil
import signal
import subprocess
import sys
import threading
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Sequence

from prs_mocap.common.errors import RenderError, RenderInterrupted

# blender/ is installed as prs_mocap.blender: its scripts run inside Blender, never imported here
BLENDER_DIR = Path(importlib.util.find_spec("prs_mocap.blender").origin).resolve().parent
RENDER_JOB = BLENDER_DIR / "render_job.py"
GRACE_S = 10.0  # SIGTERM -> SIGKILL: Blender stops within a sample loop
# variables of a foreign Python that would steer the embedded one
_FOREIGN_PYTHON_VARS = (
    "PYTHONHOME",
    "PYTHONPATH",
    "PYTHONEXECUTABLE",
    "PYTHONSTARTUP",
    "PYTHONUSERBASE",
    "PYTHONSAFEPATH",
    "VIRTUAL_ENV",
    "CONDA_PREFIX",
    "CONDA_DEFAULT_ENV",
    "__PYVENV_LAUNCHER__",
    "PYENV_VERSION",
)
_SYSTEM_BIN = ("/usr/local/bin", "/usr/bin", "/bin")


def require_bpy() -> None:
    """The bpy route needs the bpy module in this Python (the package's render extra); a
    RenderError says how to get it or to render with a Blender binary instead."""
    if importlib.util.find_spec("bpy") is None:
        raise RenderError(
            f"no bpy module in {sys.executable}: install the render extra "
            "(pip install 'prs-mocap[render]', CPython 3.11) or render with --blender PATH"
        )


def render_command(
    job_path: Path | None,
    blender: str | None = None,
    script: Path = RENDER_JOB,
    args: Sequence[str] = (),
    threads: int | None = None,
) -> list[str]:
    """The argv that runs the blender/ ``script`` (render_job.py: renders ``job_path``) with
    bpy (blender None) or a Blender binary; the script's arguments are job_path (when not
    None), then ``args``.  threads: a Blender binary's ``--threads`` (Cycles and Blender's
    task pool); the bpy module has no such argument (blender/render_server.py sizes it)."""
    argv = ([] if job_path is None else [str(job_path)]) + [str(a) for a in args]
    if blender is None:
        require_bpy()
        return [sys.executable, str(script), *argv]
    exe = shutil.which(blender) if os.sep not in blender else blender
    if exe is None or not os.access(exe, os.X_OK):
        raise RenderError(
            f"Blender not found: '{blender}' (install Debian's 'blender' package or "
            f"give --blender PATH to a Blender 3.4 or newer)"
        )
    return [
        exe,
        "-b",
        *(["--threads", str(int(threads))] if threads else []),
        "--factory-startup",
        "--python-exit-code",
        "1",
        "--python",
        str(script),
        "--",
        *argv,
    ]


def blender_env(exe: str, environ: dict[str, str] | None = None) -> dict[str, str]:
    """The environment of a Blender binary child: no foreign Python variables, and
    PATH led by the Blender binary's own folder (a distribution's Blender sits
    beside the Python it was built against) and the system folders."""
    env = {
        k: v
        for k, v in (os.environ if environ is None else environ).items()
        if k not in _FOREIGN_PYTHON_VARS
    }
    first = [os.path.dirname(os.path.realpath(exe)), *_SYSTEM_BIN]
    rest = [p for p in env.get("PATH", "").split(os.pathsep) if p]
    env["PATH"] = os.pathsep.join(dict.fromkeys(first + rest))  # ordered, without repeats
    return env


def _child_env(cmd: list[str], blender: str | None) -> dict[str, str]:
    env = blender_env(cmd[0]) if blender is not None else dict(os.environ)
    env["PYTHONUNBUFFERED"] = "1"
    return env


def _die_with_parent() -> None:
    """In the child before exec (Linux): SIGTERM when the parent dies, even by SIGKILL."""
    try:
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG
    except OSError:
        pass


def _stop_group(proc: subprocess.Popen, grace_s: float = GRACE_S) -> None:
    """SIGTERM the child's process group, SIGKILL it if still alive after grace_s; reap the
    child."""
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
    """While active (main thread only): SIGINT/SIGTERM stop the children's groups instead
    of killing the parent mid-read; the signal is remembered and re-raised after."""

    def __init__(self, procs: list[subprocess.Popen]):
        self.procs, self.signum, self.old = procs, None, {}

    def __enter__(self):
        if threading.current_thread() is threading.main_thread():
            for s in (signal.SIGINT, signal.SIGTERM):
                self.old[s] = signal.signal(s, self._handle)
        return self

    def _handle(self, signum, _frame):
        if self.signum is None:
            self.signum = signum
            for proc in list(self.procs):
                try:
                    os.killpg(proc.pid, signal.SIGTERM)
                except ProcessLookupError:
                    pass

    def __exit__(self, *exc):
        for s, h in self.old.items():
            signal.signal(s, h)
        return False


def render_processes() -> int:
    """How many Blender children render at once: one per CPU this process may use.

    Most of a small region's render is single-threaded (scene sync, the Python
    of render_job.py, the EXR write), so two children on two cores render the
    default scene's wand wave ~1.5x faster than one child with two Cycles
    threads (benchmarks/bench_render_parallel.py).  A pixel's value does not
    depend on the thread count nor on which child renders it (same bytes)."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not Linux
        return max(1, os.cpu_count() or 1)


def split_job(job: dict, parts: int) -> list[dict]:
    """The job cut into ``parts`` jobs over its captures (interleaved, so that each
    part gets a like share of every kind of capture), every one of them rendering
    its own images only.  A blend file (every capture keyframed) is saved by one
    more job that renders nothing.  One part (the job itself) when parts <= 1."""
    caps = job["captures"]
    parts = max(1, min(parts, len(caps)))
    if parts == 1:
        return [job]
    out = [dict(job, captures=caps[k::parts], blend_file=None) for k in range(parts)]
    if job.get("blend_file"):
        out.append(dict(job, captures=[dict(c, cameras=[]) for c in caps], write_visibility=False))
    return out


def write_parts(job_path: Path, job: dict, parts: int | None = None) -> list[Path]:
    """Write ``job`` to ``job_path`` (the whole job, for the record) and its parts
    (split_job) beside it as ``<name>.part<k>of<n>.json`` (``<name>.blend.json``
    for the blend file); returns the files to render (the job itself when one part)."""
    from prs_mocap.common.io import write_json

    pieces = split_job(job, render_processes() if parts is None else parts)
    write_json(job_path, job)
    if len(pieces) == 1:
        return [job_path]
    n = sum(1 for p in pieces if p.get("blend_file") is None)
    out = []
    for k, piece in enumerate(pieces):
        name = f"{job_path.stem}.part{k + 1}of{n}.json" if k < n else f"{job_path.stem}.blend.json"
        write_json(job_path.with_name(name), piece)
        out.append(job_path.with_name(name))
    return out


def _launch(job_path: Path, blender: str | None) -> subprocess.Popen:
    cmd = render_command(job_path, blender)
    return subprocess.Popen(
        cmd,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        errors="replace",
        env=_child_env(cmd, blender),
        stdin=subprocess.DEVNULL,
        start_new_session=True,
        preexec_fn=_die_with_parent if sys.platform.startswith("linux") else None,
    )


def _pump(k: int, proc: subprocess.Popen, q: queue.Queue) -> None:
    """Reader thread: the child's lines into the queue, then (k, None) at its end of output."""
    assert proc.stdout is not None
    try:
        for line in proc.stdout:
            q.put((k, line.rstrip("\n")))
    finally:
        q.put((k, None))


def run_job(
    job_path: Path, blender: str | None = None, on_line: Callable[[str], None] | None = None
) -> None:
    """Render one job in one child; see :func:`run_jobs`."""
    run_jobs([job_path], blender, on_line, parallel=1)


@dataclass
class _Children:
    """The Blender children of run_jobs: the jobs still to start, the running ones by
    start number (job, process, its last 40 output lines), the live processes (shared
    with the signal handler), the finished ones (job, pid, exit code) and the first
    failure (job, pid, exit code, its last lines)."""

    pending: list[Path]
    parallel: int
    blender: str | None
    q: queue.Queue = field(default_factory=queue.Queue)
    running: dict[int, tuple[Path, subprocess.Popen, collections.deque]] = field(
        default_factory=dict
    )
    live: list[subprocess.Popen] = field(default_factory=list)
    done: list[tuple[Path, int, int]] = field(default_factory=list)
    failed: tuple[Path, int, int, collections.deque] | None = None
    n_started: int = 0

    def start(self, sig: _Signals) -> None:
        """Start children while there are free slots, no signal and no failure."""
        while (
            self.pending
            and len(self.running) < self.parallel
            and sig.signum is None
            and self.failed is None
        ):
            path = self.pending.pop(0)
            proc = _launch(path, self.blender)
            self.running[self.n_started] = (path, proc, collections.deque(maxlen=40))
            self.live.append(proc)
            threading.Thread(target=_pump, args=(self.n_started, proc, self.q), daemon=True).start()
            self.n_started += 1

    def output(self, k: int, line: str, on_line: Callable[[str], None] | None) -> None:
        """A line of child k: kept for the failure message, passed on."""
        self.running[k][2].append(line)  # for the message only, never the verdict
        if on_line is not None:
            on_line(line)
        elif line.startswith("[") or "render_job" in line or "rror" in line:
            print(line, flush=True)

    def finished(self, k: int, sig: _Signals) -> None:
        """Child k ended its output: its exit code; the first failure stops the others."""
        path, proc, tail = self.running[k]
        code = proc.wait()
        del self.running[k]
        self.live.remove(proc)
        self.done.append((path, proc.pid, code))
        if code != 0 and self.failed is None and sig.signum is None:
            self.failed = (path, proc.pid, code, tail)
            self.pending.clear()
            for _, other, _ in self.running.values():
                _stop_group(other)

    def abandon(self) -> None:
        """Stop every running child and remove its partial files."""
        for path, proc, _ in self.running.values():
            _stop_group(proc)
            remove_partial_files(path, proc.pid)


def _interrupted(job_paths: list[Path], done: list[tuple[Path, int, int]], signum: int):
    """The RenderInterrupted of a signal, after removing the children's partial files."""
    gone = [f for path, pid, _ in done for f in remove_partial_files(path, pid)]
    name = signal.Signals(signum).name
    pids = ", ".join(str(pid) for _, pid, _ in done)
    what = (
        f"render job {job_paths[0]}"
        if len(job_paths) == 1
        else f"{len(job_paths)} render jobs ({job_paths[0].parent})"
    )
    return RenderInterrupted(
        f"{what} stopped by {name}: Blender child(ren) {pids} ended, "
        f"{len(gone)} partial files removed; rerun the same command to resume",
        signum,
    )


def _failure(done: list[tuple[Path, int, int]], failed: tuple) -> RenderError:
    """The RenderError of the first failed child, after removing every child's partial
    files; it names the job, the exit code and the child's last error line."""
    for path, pid, _ in done:
        remove_partial_files(path, pid)
    path, pid, code, tail = failed
    hint = next((ln for ln in reversed(tail) if "error" in ln.lower()), "") or next(
        (ln for ln in reversed(tail) if ln.strip()), ""
    )
    return RenderError(f"render job {path} failed (exit {code}): {hint or 'no output'}")


def run_jobs(
    job_paths: list[Path],
    blender: str | None = None,
    on_line: Callable[[str], None] | None = None,
    parallel: int | None = None,
) -> None:
    """Render jobs, up to ``parallel`` children at once (default render_processes());
    lines of the children's output go to ``on_line`` (default: stdout).

    Raises RenderError if a child exits non-zero (the others are stopped, every
    child's partial files removed), RenderInterrupted (after stopping every child
    and removing their partial files) on SIGINT/SIGTERM."""
    ch = _Children([Path(p) for p in job_paths], max(1, parallel or render_processes()), blender)
    with _Signals(ch.live) as sig:
        try:
            while ch.pending or ch.running:
                ch.start(sig)
                if not ch.running:
                    break
                if sig.signum is not None:  # SIGTERM went to every group; escalate where ignored
                    for _, proc, _ in list(ch.running.values()):
                        _stop_group(proc)
                try:
                    k, line = ch.q.get(timeout=0.5)
                except queue.Empty:
                    continue
                if line is not None:
                    ch.output(k, line, on_line)
                else:
                    ch.finished(k, sig)
        except BaseException:
            ch.abandon()
            raise
    if sig.signum is not None:
        raise _interrupted(job_paths, ch.done, sig.signum)
    if ch.failed is not None:
        raise _failure(ch.done, ch.failed)
