"""JSON files of the run directory: every layer reads and writes them here.
Writes go through :mod:`prs_mocap.common.atomic` (temporary file, fsync, rename), so a
reader never sees a half-written file and a killed writer loses nothing;
reads raise one-line errors that name the file.  ``tomllib`` is the TOML reader of every
layer (the standard library's, or its tomli package before Python 3.11)."""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Any

from prs_mocap.common.atomic import write_text_atomic
from prs_mocap.common.errors import MissingFileError, RunFileError

if sys.version_info >= (3, 11):
    import tomllib
else:  # the same parser, packaged
    import tomli as tomllib

__all__ = ["write_json", "read_json", "tomllib"]


def write_json(path: str | Path, data: Any, indent: int | None = 1, newline: bool = True) -> None:
    """Write ``data`` as JSON to ``path`` atomically (parents created).  ``newline``
    ends the file with "\\n" (every file but the reconstructions, whose format is fixed)."""
    write_text_atomic(path, json.dumps(data, indent=indent) + ("\n" if newline else ""))


def read_json(path: str | Path, what: str = "file") -> Any:
    """Read JSON with an error that names the file."""
    p = Path(path)
    try:
        return json.loads(p.read_text())
    except FileNotFoundError:
        raise MissingFileError(f"{p}: {what} not found") from None
    except json.JSONDecodeError as e:
        raise RunFileError(f"{p}: {what} is not valid JSON ({e})") from None
