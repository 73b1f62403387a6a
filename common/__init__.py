"""Pieces every layer may import (numpy and stdlib only): domain errors
(``errors``), atomic writes (``atomic``), JSON files (``io``), seeded random
streams (``rng``) and rigid-body geometry (``geometry``)."""
