"""Domain errors: problems with what the user gave (scene, options, run directory,
renders), as opposed to bugs.  ``prs-mocap`` prints a :class:`MocapError` as one
line naming the file, key or capture, and lets every other exception keep its
traceback.  Each class also derives from the builtin it replaces, so callers
that catch ``ValueError`` or ``OSError`` keep working.  Stdlib only: rig/,
reconstruction/, calibration/ and pipeline/ all import it (blender/ does not:
the render child reports through its exit code).
"""

from __future__ import annotations

__all__ = [
    "MocapError",
    "UsageError",
    "RunFileError",
    "MissingFileError",
    "RenderError",
    "RenderInterrupted",
    "ClusterError",
]


class MocapError(Exception):
    """Base class: a message for the user, printed as one line without a traceback."""


class UsageError(MocapError, ValueError):
    """A bad command-line option or argument."""


class RunFileError(MocapError, ValueError):
    """A file of the run directory is unreadable or malformed (the message names it)."""


class MissingFileError(MocapError, FileNotFoundError):
    """A file or folder the stage needs is not there (the message names it and what makes it)."""


class RenderError(MocapError, RuntimeError):
    """A render job failed (the message names the job file and the child's exit code)."""


class RenderInterrupted(MocapError):
    """A render was stopped by SIGINT or SIGTERM; the Blender child is gone and its
    partial files are removed, so a rerun resumes.  ``signum`` is the signal."""

    def __init__(self, message: str, signum: int):
        super().__init__(message)
        self.signum = signum


class ClusterError(MocapError):
    """The Dask cluster cannot run a study: the scheduler is unreachable or went away,
    or a worker is unfit (the message names the scheduler or the workers, one line each)."""
