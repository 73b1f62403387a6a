"""Atomic JSON files: write to a temporary file in the same folder, then rename,
so a reader never sees a half-written file and a killed writer loses nothing."""
from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from common.atomic import write_text_atomic
from common.errors import MissingFileError, RunFileError


def write_json(path: str | Path, data: Any, indent: int | None = 1) -> None:
    """Write ``data`` as JSON to ``path`` atomically (parents created)."""
    write_text_atomic(path, json.dumps(data, indent=indent) + "\n")


def read_json(path: str | Path, what: str = "file") -> Any:
    """Read JSON with an error that names the file."""
    p = Path(path)
    try:
        return json.loads(p.read_text())
    except FileNotFoundError:
        raise MissingFileError(f"{p}: {what} not found") from None
    except json.JSONDecodeError as e:
        raise RunFileError(f"{p}: {what} is not valid JSON ({e})") from None
