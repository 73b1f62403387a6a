"""Marker layout: a design quantity, seeded, and always placed.

- layouts whose first greedy pass placed every marker are unchanged (hashes of the
  layouts main made at d6550b7, before the restart existed);
- a greedy pass that paints itself into a corner restarts (seeded) instead of
  failing the scene; the layout meets the separation rules;
- ``[markers] layout_base_seed`` draws the layout from another seed than the scene's.
"""
from __future__ import annotations

import dataclasses
import hashlib
from itertools import combinations

import numpy as np
import pytest

from prs_mocap.rig.as_built import as_built_geometry
from prs_mocap.rig.geometry import design_geometry
from prs_mocap.rig.markers import marker_set
from prs_mocap.rig.scene import SceneError, load_scene, parse_scene

# sha256 (16 hex) of local + normals + labels of the designed layout, made by main
# at d6550b7 (greedy placement without restarts) for seeds whose placement succeeded
MAIN_LAYOUTS = {
    ("scenes/vandriel2009.toml", 2009): "03586492df4bbdf6",
    ("scenes/vandriel2009.toml", 2010): "c6bdf86b2ac8f38a",
    ("scenes/vandriel2009.toml", 2016): "818f15cacf145973",
    ("scenes/as_built.toml", 4242): "393caf0adad572c9",
    ("tests/data/as_built_mini.toml", 4242): "393caf0adad572c9",
}
# seeds where main's greedy pass failed ("cannot place 2 markers on body 'carriageN'")
MAIN_FAILED = [("scenes/as_built.toml", 4243), ("scenes/as_built.toml", 4253),
               ("tests/data/study_tiny.toml", 2012), ("tests/data/study_tiny.toml", 2023)]


def layout_hash(ms) -> str:
    return hashlib.sha256(ms.local.tobytes() + ms.normals.tobytes() + "|".join(ms.labels).encode()).hexdigest()[:16]


def scene_at(path: str, seed: int):
    return dataclasses.replace(load_scene(path), seed=seed)


@pytest.mark.parametrize("path,seed", sorted(MAIN_LAYOUTS))
def test_layouts_that_placed_are_unchanged(path, seed):
    sc = scene_at(path, seed)
    assert layout_hash(marker_set(sc, design_geometry(sc))) == MAIN_LAYOUTS[(path, seed)]


@pytest.mark.parametrize("path,seed", MAIN_FAILED)
def test_a_stuck_placement_restarts(path, seed):
    sc = scene_at(path, seed)
    ms = marker_set(sc, design_geometry(sc))
    mk = sc.markers
    assert len(ms.labels) == mk.platform + 3 * (mk.leg + mk.carriage + mk.rail)
    for body in set(ms.bodies):
        p = ms.local[ms.of_body(body)]
        d = sorted(np.linalg.norm(a - b) for a, b in combinations(p, 2))
        assert min(d) >= 3 * mk.diameter_mm, body            # three diameters apart
        if len(p) >= 3:
            assert min(np.diff(d)) >= 5.0, body               # distances tell markers apart
    # seeded: the same again, and the as-built bodies carry the same layout
    assert layout_hash(marker_set(sc, design_geometry(sc))) == layout_hash(ms)
    np.testing.assert_array_equal(marker_set(sc, as_built_geometry(sc)).local[ms.of_body("carriage1")],
                                  ms.local[ms.of_body("carriage1")])


def test_an_impossible_count_still_names_its_body():
    text = open("tests/data/study_tiny.toml").read().replace("carriage = 2", "carriage = 4")
    sc = parse_scene(text, "four.toml")
    with pytest.raises(SceneError, match="cannot place 4 markers on body 'carriage1'"):
        marker_set(sc, design_geometry(sc))


def test_layout_base_seed_replaces_the_scene_seed_for_the_layout_only():
    text = open("tests/data/study_tiny.toml").read()
    a = parse_scene(text, "a.toml")                                   # seed 2010
    b = parse_scene(text.replace("seed = 2010", "seed = 2011").replace(
        "[markers]", "[markers]\nlayout_base_seed = 2010"), "b.toml")
    c = parse_scene(text.replace("seed = 2010", "seed = 2011"), "c.toml")
    assert b.markers.layout_base_seed == 2010 and a.markers.layout_base_seed is None
    la, lb, lc = (marker_set(s, design_geometry(s)).local for s in (a, b, c))
    np.testing.assert_array_equal(la, lb)
    assert not np.allclose(la, lc)                                    # the default follows the seed
    # the build is still drawn from the scene seed
    legs = {k: [leg.leg_length for leg in as_built_geometry(s).legs] for k, s in zip("abc", (a, b, c))}
    assert legs["b"] == legs["c"] != legs["a"]
    with pytest.raises(SceneError, match="markers.layout_base_seed"):
        parse_scene(text.replace("[markers]", "[markers]\nlayout_base_seed = -1"), "n.toml")
    with pytest.raises(SceneError, match="markers.layout_base_seed"):
        parse_scene(text.replace("[markers]", "[markers]\nlayout_base_seed = 1.5"), "f.toml")
