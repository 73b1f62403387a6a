"""Edits of a scene file's TOML text that keep its comments and layout (tomlkit): the
study's draws (seed, pinned marker layout) and the planned scene of `prs-mocap plan`.

Keys are dotted paths ("seed", "markers.leg").  A value replaces the key's value and its
end-of-line comment (``notes`` gives the new comment, none otherwise); a key that is not
there is added right below its table's header, and a missing table at the end of the
file.  A dict value is a table, a list of dicts an array of tables; the note of a new
table is written as comment lines above its header.  The edited text is parsed back:
it must hold every value set and none of the tables dropped.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from typing import Any

import tomlkit
from tomlkit.container import Container
from tomlkit.exceptions import TOMLKitError
from tomlkit.items import AoT, InlineTable, Table

from prs_mocap.common.io import tomllib
from prs_mocap.rig.scene import SceneError

__all__ = ["edit_scene_text"]

# where a note starts: the column of the pin comment in every study's draw scenes (a rerun
# of a study compares each draw's scene text with the one it wrote)
NOTE_COLUMN = 33


def edit_scene_text(
    text: str,
    file: str,
    values: Mapping[str, Any],
    *,
    notes: Mapping[str, str] | None = None,
    drop: Iterable[str] = (),
) -> str:
    """``text`` with the top-level tables ``drop`` removed, then every ``values`` key set;
    ``file`` names the scene in errors (SceneError, one line naming the file and key)."""
    notes = dict(notes or {})
    try:
        doc = tomlkit.parse(text)
    except TOMLKitError as e:
        raise SceneError(f"{file}: not valid TOML: {e}") from None
    drop = [name for name in drop if name in doc]
    for name in drop:
        del doc[name]
    for key, value in values.items():
        try:
            _set(doc, key, value, notes)
        except (TOMLKitError, TypeError, ValueError) as e:
            raise SceneError(f"{file}: key '{key}': cannot set it ({e})") from None
    out = tomlkit.dumps(doc)
    _check(out, values, drop, file)
    return out


def _set(doc: Container, key: str, value: Any, notes: Mapping[str, str]) -> None:
    """doc[key] = value, the tables on the way created (each with its note, if any)."""
    path = key.split(".")
    table: Any = doc
    for i, name in enumerate(path[:-1]):
        if name not in table:
            _add(table, name, tomlkit.table(), notes.get(".".join(path[: i + 1])))
        table = table[name]
        if not isinstance(table, (Table, InlineTable, Container)):
            raise ValueError(f"'{'.'.join(path[: i + 1])}' is not a table")
    name, item = path[-1], tomlkit.item(_plain(value))
    if name in table:
        table[name] = item
        _note(table[name], name, notes.get(key))
    else:
        _add(table, name, item, notes.get(key))


def _plain(value: Any) -> Any:
    """Python values for tomlkit (numpy scalars and arrays as ints, floats and lists)."""
    if isinstance(value, Mapping):
        return {k: _plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    return value.tolist() if hasattr(value, "tolist") else value


def _add(table: Any, name: str, item: Any, note: str | None) -> None:
    """A new key right below its table's header (above the keys, their comments and the
    sub-tables), a new table after everything, its note above its header."""
    body = table.value if isinstance(table, Table) else table
    if isinstance(item, (Table, AoT)):
        if note:
            body.add(tomlkit.nl())
            for line in note.splitlines():
                body.add(tomlkit.comment(line))
        body.append(name, item)
        if note and isinstance(item, Table):
            item.trivia.indent = ""  # the header right below its comment lines
        return
    if isinstance(table, Table) and body.body:
        body._insert_at(0, name, item)  # tomlkit has no public insert; append goes after the
        # table's trailing comments, which introduce the next table
    else:  # an empty table, an inline one, or the document (its keys come before its tables)
        table[name] = item
    _note(table[name], name, note)


def _note(item: Any, name: str, note: str | None) -> None:
    """``note`` as the item's end-of-line comment, from NOTE_COLUMN on (none: no comment)."""
    if isinstance(item, (Table, AoT, InlineTable)):
        return
    width = len(f"{name} = {item.as_string()}")
    item.trivia.comment_ws = " " * max(2, NOTE_COLUMN - width) if note else ""
    item.trivia.comment = f"# {note}" if note else ""


def _check(out: str, values: Mapping[str, Any], drop: list[str], file: str) -> None:
    data = tomllib.loads(out)
    for key, want in values.items():
        got: Any = data
        for name in key.split("."):
            got = got.get(name) if isinstance(got, dict) else None
        if got != _plain(want):
            raise SceneError(f"{file}: key '{key}': the edited scene holds {got!r}, not {want!r}")
    for name in drop:
        if name in data and name not in {k.split(".")[0] for k in values}:
            raise SceneError(f"{file}: table [{name}] is still in the edited scene")
