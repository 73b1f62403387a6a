"""Atomic JSON files: write to a temporary file in the same folder, then rename,
so a reader never sees a half-written file and a killed writer loses nothing."""
from __future__ import annotations

import json
import os
import tempfile
from pathlib import Path
from typing import Any


def write_text(path: str | Path, text: str) -> None:
    """Write ``text`` to ``path`` atomically (parents created)."""
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{p.name}.", suffix=".tmp", dir=p.parent)
    try:
        with os.fdopen(fd, "w") as f:
            f.write(text)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, p)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def write_json(path: str | Path, data: Any, indent: int | None = 1) -> None:
    """Write ``data`` as JSON to ``path`` atomically (parents created)."""
    write_text(path, json.dumps(data, indent=indent) + "\n")


def read_json(path: str | Path, what: str = "file") -> Any:
    """Read JSON with an error that names the file."""
    p = Path(path)
    try:
        return json.loads(p.read_text())
    except FileNotFoundError:
        raise FileNotFoundError(f"{p}: {what} not found") from None
    except json.JSONDecodeError as e:
        raise ValueError(f"{p}: {what} is not valid JSON ({e})") from None
