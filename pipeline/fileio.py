"""Moved to :mod:`common.io` (every layer writes its JSON there); this name stays
only so that branches written against it still import."""
from common.io import read_json, write_json  # noqa: F401
