"""The Dask cluster of `prs-mocap study`: connecting to the scheduler, the checks
every worker passes before a draw is submitted, and a one-line error when the
scheduler goes away.

A worker is fit for a study when it

- imports this package with the same source as the command (the version, and the
  file of every ``prs_mocap`` module the command has loaded);
- sees STUDY: it reads the token file the command has just written there (STUDY
  must be on a filesystem every worker shares, at the same path);
- runs one thread: a render and the analysis each expect one core per worker
  (``dask worker ADDRESS --nthreads 1``, one worker per core);
- has a renderer: the bpy module, or the Blender binary given by ``--blender``.

Each problem is one line naming the workers that have it (ClusterError).  A worker
whose BLAS thread settings differ from the command's (prs_mocap.common.blas) is
only warned about: its draws are valid but differ from `prs-mocap run` in the
last bits.  The checks run on the workers running when the study starts; a worker
that joins later is not checked, but every task checks that it sees its draw
(tasks.require_study).
"""

from __future__ import annotations

import contextlib
import hashlib
import os
import re
import sys
import time
import uuid
from collections import defaultdict
from pathlib import Path

from prs_mocap.common.atomic import write_text_atomic
from prs_mocap.common.blas import BLAS_THREADS
from prs_mocap.common.errors import ClusterError, MocapError

TOKEN_NAME = ".prs-mocap-worker-check"
_SHOWN = 3  # worker addresses named on a line before "and N more"


def connect(scheduler: str):
    """A distributed.Client of the scheduler at ``scheduler``, or a ClusterError naming it
    (after Dask's connect timeout, distributed.comm.timeouts.connect: 30 s by default)."""
    from distributed import Client

    try:
        return Client(scheduler)
    except (OSError, TimeoutError, ValueError, TypeError) as e:
        raise ClusterError(f"cannot reach the Dask scheduler at {scheduler}: {e}") from None


def running_workers(client) -> list[str]:
    """The addresses of the scheduler's running workers.  A worker that failed to start
    (one that cannot unpickle a study's worker plugin lacks the package) stays listed
    as closing until the scheduler gives up on it; it takes no task and would not
    answer a check."""
    workers = client.scheduler_info()["workers"]
    return sorted(a for a, w in workers.items() if w.get("status") == "running")


def wait_for_workers(client, scheduler: str) -> None:
    """Block until the scheduler has a worker, saying so if it has none yet (a batch
    system may start them later); Ctrl-C stops the command as at any other time."""
    if not running_workers(client):
        print(
            f"study: no workers at {scheduler} yet, waiting for the first "
            f"(start them with `dask worker {scheduler} --nthreads 1`)",
            flush=True,
        )
        while not running_workers(client):
            time.sleep(1.0)


def _digest(path: str) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()[:16]


def module_digests() -> dict[str, str]:
    """{module name: digest of its source file} of every loaded ``prs_mocap`` module."""
    return {
        name: _digest(mod.__file__)
        for name, mod in sorted(sys.modules.items())
        if (name == "prs_mocap" or name.startswith("prs_mocap.")) and getattr(mod, "__file__", None)
    }


def _version() -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("prs-mocap")
    except PackageNotFoundError:
        return "not installed"


def worker_report(
    token_path: str, digests: dict[str, str], blender: str | None, dask_worker=None
) -> dict:
    """Runs on each worker (``client.run``): what the checks need to know of it."""
    import importlib.util

    from prs_mocap.lab.render import render_command
    from prs_mocap.studies.tasks import RENDER_SERVER

    differ = []
    for name, digest in digests.items():
        try:
            spec = importlib.util.find_spec(name)
            same = spec is not None and spec.origin is not None and _digest(spec.origin) == digest
        except (ImportError, OSError, ValueError):
            same = False
        if not same:
            differ.append(name)
    try:
        token = Path(token_path).read_text()
    except OSError as e:
        token = f"cannot read its token file {TOKEN_NAME}: {e.strerror or e}"
    try:
        render_command(RENDER_SERVER, blender)
        renderer = None
    except MocapError as e:
        renderer = str(e)
    return {
        "version": _version(),
        "differ": differ,
        "token": token,
        "nthreads": dask_worker.state.nthreads if dask_worker is not None else 1,
        "renderer": renderer,
        "blas": {k: os.environ.get(k) for k in BLAS_THREADS},
    }


def _problems(r: dict | BaseException, token: str, study: Path, scheduler: str) -> list[str]:
    """One worker's problems, each a phrase that follows ``worker ADDRESS:``."""
    if isinstance(r, BaseException):
        # a worker that cannot unpickle the check reports its ImportError wrapped
        missing = re.search(r"No module named '[^']+'", str(r))
        if isinstance(r, ImportError) or missing:
            return [
                f"cannot import prs_mocap ({missing.group(0) if missing else r}): install "
                f"prs-mocap[render]=={_version()} in the Python that runs `dask worker`"
            ]
        return [f"the worker check failed ({type(r).__name__}: {r})"]
    out = []
    if r["version"] != _version() or r["differ"]:
        out.append(
            f"runs prs-mocap {r['version']} with {len(r['differ'])} modules unlike this "
            f"command's {_version()} (e.g. {(r['differ'] or ['?'])[0]}): install the same "
            "version on every worker"
        )
    if r["token"] != token:
        seen = (
            r["token"]
            if r["token"].startswith("cannot")
            else f"its token file {TOKEN_NAME} is another study's"
        )
        out.append(
            f"does not see the study folder {study} ({seen}): put STUDY on a filesystem "
            "every worker mounts at the same path"
        )
    if r["nthreads"] != 1:
        out.append(
            f"runs {r['nthreads']} threads; a render and the analysis expect one core per "
            f"worker: start workers with `dask worker {scheduler} --nthreads 1`, one per core"
        )
    if r["renderer"]:
        out.append(f"cannot render: {r['renderer']}")
    return out


def _who(addresses: list[str]) -> str:
    more = len(addresses) - _SHOWN
    named = ", ".join(addresses[:_SHOWN]) + (f" and {more} more" if more > 0 else "")
    return ("worker " if len(addresses) == 1 else "workers ") + named


def check_workers(client, study: Path, blender: str | None, scheduler: str) -> int:
    """Check every running worker of ``client`` (module docstring); returns how many.

    Raises ClusterError with one line per problem, naming the workers that have it.
    The token file in STUDY is removed again."""
    token = uuid.uuid4().hex
    token_path = Path(study).resolve() / TOKEN_NAME
    write_text_atomic(token_path, token)
    try:
        reports = client.run(
            worker_report,
            str(token_path),
            module_digests(),
            blender,
            workers=running_workers(client),
            on_error="return",
        )
        odd = [a for a, r in reports.items() if isinstance(r, dict) and r["differ"]]
        if odd:  # once more, after a source file being rewritten right now has settled
            time.sleep(2.0)
            again = module_digests()
            reports.update(client.run(worker_report, str(token_path), again, blender, workers=odd))
    finally:
        token_path.unlink(missing_ok=True)
    lines: dict[str, list[str]] = defaultdict(list)
    for addr, r in sorted(reports.items()):
        for p in _problems(r, token, token_path.parent, scheduler):
            lines[p].append(addr)
    if lines:
        raise ClusterError("\n".join(f"{_who(a)}: {p}" for p, a in lines.items()))
    mine = {k: os.environ.get(k) for k in BLAS_THREADS}
    odd = sorted(a for a, r in reports.items() if r["blas"] != mine)
    if odd:
        print(
            f"study: warning: {_who(odd)}: BLAS threads {reports[odd[0]]['blas']}, this "
            f"command's {mine}: their draws differ from `prs-mocap run` in the last bits "
            "(start workers under their nanny, the default, or with OMP_NUM_THREADS=1)",
            file=sys.stderr,
            flush=True,
        )
    return len(reports)


def draws_done(rows: list[tuple[int, int, Path]]) -> int:
    """How many of the study's draws have their result.json (finished or failed)."""
    return sum((run / "result.json").exists() for _, _, run in rows)


@contextlib.contextmanager
def scheduler_guard(client, scheduler: str, study: Path, rows: list):
    """Turn the loss of the scheduler while the study runs into one ClusterError line
    naming it; every file the tasks finished stays, so a rerun resumes."""
    from concurrent.futures import CancelledError

    from distributed.comm.core import CommClosedError

    try:
        yield
    except (CancelledError, CommClosedError, OSError, TimeoutError):
        if client.status == "running":
            raise
        import logging

        # the client's reconnection attempts would follow the one line with tracebacks
        logging.getLogger("distributed.client").setLevel(logging.CRITICAL)
        raise ClusterError(
            f"lost the Dask scheduler {scheduler}: "
            f"{draws_done(rows)} of {len(rows)} draws finished, kept in {study}; "
            "rerun the same command with a running scheduler to resume"
        ) from None
