"""Scene loader: every key validated, one-line errors naming file, key and expectation."""
import json
import re
import tomllib
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from prs_mocap.rig.scene import SceneError, load_scene, parse_scene

DEFAULT = Path("scenes/vandriel2009.toml")
BASE = tomllib.loads(DEFAULT.read_text())


def dump(d: dict) -> str:
    """Minimal TOML writer for the scene's shapes (tables, arrays of tables, scalars, lists)."""
    def val(v):
        if isinstance(v, bool):
            return "true" if v else "false"
        if isinstance(v, str):
            return json.dumps(v, ensure_ascii=False)   # JSON escapes are valid TOML basic-string escapes
        if isinstance(v, list):
            return "[" + ", ".join(val(x) for x in v) + "]"
        return repr(v)

    lines, tables = [], []
    for k, v in d.items():
        if isinstance(v, dict):
            tables.append((k, v))
        else:
            lines.append(f"{k} = {val(v)}")
    for k, t in tables:
        lines.append(f"[{k}]")
        sub = []
        for kk, vv in t.items():
            if isinstance(vv, list) and vv and isinstance(vv[0], dict):
                sub.append((kk, vv))
            else:
                lines.append(f"{kk} = {val(vv)}")
        for kk, items in sub:
            for it in items:
                lines.append(f"[[{k}.{kk}]]")
                lines += [f"{a} = {val(b)}" for a, b in it.items()]
    return "\n".join(lines) + "\n"


def copy():
    import copy as c
    return c.deepcopy(BASE)


def err(d) -> str:
    with pytest.raises(SceneError) as e:
        parse_scene(dump(d), "bad.toml")
    msg = str(e.value)
    assert "\n" not in msg and msg.startswith("bad.toml")
    return msg


def test_shipped_scenes_load():
    for f in ("vandriel2009", "as_built", "cartesian3"):
        s = load_scene(f"scenes/{f}.toml")
        assert s.name == f
    assert parse_scene(dump(BASE), "x.toml") == load_scene(DEFAULT)   # dump() round-trips


def test_missing_key():
    d = copy(); del d["manipulator"]["leg_length_mm"]
    assert "key 'manipulator.leg_length_mm': missing" in err(d)


def test_unknown_key():
    d = copy(); d["manipulator"]["leg_lenght_mm"] = 3.0
    assert "unknown key 'manipulator.leg_lenght_mm'" in err(d)


def test_wrong_type():
    d = copy(); d["markers"]["platform"] = 2.5
    assert "key 'markers.platform': expected an integer" in err(d)
    d = copy(); d["render"] = {"glints": 1}
    assert "key 'render.glints': expected true or false" in err(d)


def test_out_of_range():
    d = copy(); d["manipulator"]["leg_length_mm"] = -1.0
    assert re.search(r"key 'manipulator.leg_length_mm': expected a value > 0, got -1.0", err(d))
    d = copy(); d["manipulator"]["q_home_mm"] = 500.0
    assert "q_home_mm" in err(d)


def test_wrong_vector_length_and_camera_errors():
    d = copy(); d["manipulator"]["rail_azimuth_deg"] = [0.0, 120.0]
    assert "expected a list of 3 numbers" in err(d)
    d = copy(); d["cameras"]["camera"][1]["name"] = d["cameras"]["camera"][0]["name"]
    assert "unique names" in err(d)
    d = copy(); d["cameras"]["camera"][2]["lens_mm"] = "12"
    assert "key 'cameras.camera[2].lens_mm': expected a number" in err(d)


def test_bad_toml_and_missing_file(tmp_path):
    with pytest.raises(SceneError, match="not valid TOML"):
        parse_scene("a = = 1", "f.toml")
    with pytest.raises(SceneError, match="cannot read scene file"):
        load_scene(tmp_path / "nope.toml")


SECTIONS = [(s, k) for s, t in BASE.items() if isinstance(t, dict) for k, v in t.items()
            if not (isinstance(v, list) and v and isinstance(v[0], dict))]


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(target=st.sampled_from(SECTIONS),
       value=st.one_of(st.integers(-10**6, 10**6), st.floats(allow_nan=False, allow_infinity=False),
                       st.booleans(), st.text(max_size=5), st.lists(st.floats(-1e3, 1e3), max_size=4)))
def test_any_single_value_either_loads_or_names_its_key(target, value):
    """Replace one value by anything: the loader accepts it or names exactly that key."""
    sec, key = target
    d = copy(); d[sec][key] = value
    try:
        s = parse_scene(dump(d), "h.toml")
    except SceneError as e:
        msg = str(e)
        assert "\n" not in msg and msg.startswith("h.toml")
        assert f"{sec}.{key}" in msg or "manipulator." in msg or "blobs." in msg   # cross-checks name their key
    else:
        got = getattr(getattr(s, sec), key)
        assert got == (tuple(value) if isinstance(value, list) else value)


@settings(max_examples=60, deadline=None)
@given(name=st.text(alphabet="abcdefghij_", min_size=1, max_size=12))
def test_unknown_keys_anywhere_are_rejected(name):
    d = copy()
    d["markers"][name] = 1
    if name in BASE["markers"] or name in ("diameter_mm", "stem_length_mm", "platform", "leg",
                                           "carriage", "rail", "layout_seed"):
        return
    assert f"unknown key 'markers.{name}'" in err(d)


def test_job_default_samples_is_the_scenes():
    """[render] samples has one owner, rig/scene.py; blender/job.py (which may not import
    rig/) repeats its default for jobs that omit "samples": the two must agree."""
    import dataclasses

    from blender.job import DEFAULT_SAMPLES
    from prs_mocap.rig.scene import Render
    assert DEFAULT_SAMPLES == {f.name: f.default for f in dataclasses.fields(Render)}["samples"] == 32


def test_sensor_and_blobs_sections_match_the_models_they_build():
    """[sensor] and [blobs] are owned by rig/scene.py (keys, defaults, ranges, one-line
    errors); reconstruction's SensorModel and BlobConfig are built from them
    (prs_mocap.reconstruction.capture.sensor_and_blobs) and may add non-scene parameters
    (BlobConfig's saturation_level, weight_floor, support_floor) but not disagree:
    every scene key is a model field with the same default."""
    import dataclasses

    from prs_mocap.reconstruction.blobs import BlobConfig
    from prs_mocap.reconstruction.sensor import SensorModel
    from prs_mocap.rig.scene import Blobs, Sensor

    def defaults(cls):
        return {f.name: f.default for f in dataclasses.fields(cls)}
    for section, model in ((Sensor, SensorModel), (Blobs, BlobConfig)):
        scene, built = defaults(section), defaults(model)
        assert {k: built.get(k) for k in scene} == scene, (section.__name__, model.__name__)


def test_models_refuse_unknown_keys_as_the_scene_loader_does():
    """SensorModel.from_dict and BlobConfig.from_dict check their table with the scene loader's
    own check_keys: the same one-line SceneError naming the file and the key."""
    from prs_mocap.reconstruction.blobs import BlobConfig
    from prs_mocap.reconstruction.sensor import SensorModel

    for table, model in (("sensor", SensorModel), ("blobs", BlobConfig)):
        with pytest.raises(SceneError, match=rf"^s.toml: unknown key '{table}.gian' \(expected one of: "):
            model.from_dict({"gian": 1.0}, "s.toml")
        d = copy(); d[table] = {"gian": 1.0}
        assert err(d).startswith(f"bad.toml: unknown key '{table}.gian' (expected one of: ")
    assert SensorModel.from_dict({"frames": 7}).frames == 7
    assert BlobConfig.from_dict(None) == BlobConfig()
