"""rig/scene_edit.py: the study's draw scenes and the planned scene of `prs-mocap plan` load to
the values set and nothing else, and the scene file's comments survive the edit."""
import dataclasses
import tomllib
from pathlib import Path

import numpy as np
import pytest

from prs_mocap.planning.design import DesignResult
from prs_mocap.rig.scene import SceneError, load_scene, parse_scene
from prs_mocap.rig.scene_edit import edit_scene_text
from prs_mocap.rig.schedules import Capture
from prs_mocap.stages.plan import planned_scene_text
from prs_mocap.studies.study import draw_scene_text, pin_layout_text

AS_BUILT = Path("scenes/as_built.toml")


def test_draw_scene_loads_the_base_scene_with_its_seed_and_layout_pinned():
    text = AS_BUILT.read_text()
    base = load_scene(AS_BUILT)
    drawn = draw_scene_text(pin_layout_text(text, base.seed, "s.toml"), base.seed + 3, "s.toml")
    pinned = dataclasses.replace(base.markers, layout_base_seed=base.seed)
    want = dataclasses.replace(base, seed=base.seed + 3, path="d.toml", markers=pinned)
    assert parse_scene(drawn, "d.toml") == want
    # every line but the seed's is kept, comments included; the pin is one new line
    old, new = text.splitlines(), drawn.splitlines()
    assert [x for x in new if not x.startswith("layout_base_seed")] == \
        [f"seed = {base.seed + 3}" if x.startswith("seed =") else x for x in old]
    assert "[markers]                       # paper's Figure 4, glued by hand" in new
    pin = new.index("[markers]                       # paper's Figure 4, glued by hand") + 1
    assert new[pin].startswith(f"layout_base_seed = {base.seed}") and new[pin].endswith(
        "# pinned by prs-mocap study: the draws share one layout")


def test_planned_scene_loads_the_plan_and_keeps_the_rest():
    text = AS_BUILT.read_text()
    q = [np.array([0.0, 0.0, 0.0]), np.array([60.0, 60.0, 60.0]), np.array([120.0, 120.0, 120.0]),
         np.array([12.345678, 80.5, 33.33333])]
    caps = [Capture(f"phase1.{k + 1}", "phase1", v) for k, v in enumerate(q[:3])] + \
        [Capture("general.1", "general", q[3])]
    res = DesignResult(captures=caps, leg_markers=np.int64(5), se={"S_1": 0.1},
                       targets={"S_1": 0.2}, met=True, unmet=[], needed_captures=4, history=[],
                       options={}, wand_frames=1700)
    caps = caps + [Capture("validation.1", "validation", np.array([50.0, 55.0, 60.0]))]
    planned = planned_scene_text(str(AS_BUILT), res, caps)
    want = tomllib.loads(text)
    want["name"] = "as_built_planned"
    want["markers"]["leg"] = 5
    want["wand"] = {"frames": 1700}
    # q written to 0.1 um: the planned poses are those decimals
    want["schedule"] = {"capture": [
        {"id": c.id, "kind": c.kind, "q_mm": [round(float(v), 4) for v in c.q]} for c in caps]}
    assert tomllib.loads(planned) == want
    scene = parse_scene(planned, "p.toml")
    assert [c.q_mm for c in scene.schedule.capture][3] == (12.3457, 80.5, 33.3333)
    assert [c.kind for c in scene.schedule.capture][4] == "validation"
    for line in ("placement_mm = 1.0              # sigma of each marker's gluing error, per axis",
                 "[lframe]                        # laid by hand on the floor: the world frame "
                 "is its frame",
                 "# The vandriel2009 design built with realistic manufacturing and assembly"):
        assert line in planned.splitlines()
    assert "# predicted SE / target: S_1 0.50\n[[schedule.capture]]\n" in planned
    assert "phase1_captures" not in planned              # the old [schedule] is gone, all of it


def test_new_keys_and_tables_and_errors():
    text = 'seed = 1  # base\n\n[a]  # table a\nx = 1  # one\n# about b\n[b]\ny = 2\n'
    out = edit_scene_text(text, "s.toml", {"a.z": 3, "c.w": [1.5, 2.0], "top": "t"},
                          notes={"a.z": "new", "c": "a new table"})
    assert tomllib.loads(out) == {"seed": 1, "top": "t", "a": {"x": 1, "z": 3}, "b": {"y": 2},
                                  "c": {"w": [1.5, 2.0]}}
    assert out.startswith('seed = 1  # base\ntop = "t"\n')   # top-level keys before the tables
    assert "[a]  # table a\nz = 3" in out and "x = 1  # one\n# about b\n[b]" in out
    assert out.endswith("# a new table\n[c]\nw = [1.5, 2.0]\n")
    assert edit_scene_text(text, "s.toml", {}, drop=("a",)) == 'seed = 1  # base\n\n[b]\ny = 2\n'
    with pytest.raises(SceneError, match=r"^s.toml: key 'seed.x': cannot set it"):
        edit_scene_text(text, "s.toml", {"seed.x": 1})
    with pytest.raises(SceneError, match=r"^bad.toml: not valid TOML"):
        edit_scene_text("a = [", "bad.toml", {"a": 1})
