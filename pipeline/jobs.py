"""Render jobs: everything Blender needs, solved beforehand by rig/ (DESIGN.md).

A job is data: body world matrices per capture from the as-built forward
kinematics at the commanded q, marker layout in the body frames, body shapes,
and the cameras as Blender parameters.  The schema is documented in
``blender/job.py``.  Units: mm; world = base frame.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from reconstruction.camera import Camera
from rig.bodies import body_names, body_transforms, parent_of, shapes
from rig.cameras import blender_rotation, opencv_camera
from rig.as_built import as_built_geometry, glued_markers
from rig.design import MASK_CAPTURE, Design
from rig.geometry import Geometry
from rig.kinematics import forward
from rig.markers import MarkerSet
from rig.scene import CameraSpec, Scene
from rig.schedules import Capture



def nominal_camera(spec: CameraSpec, scene: Scene) -> Camera:
    """The camera a scene specifies, in the OpenCV convention of DESIGN.md (rig.cameras)."""
    K, R, t = opencv_camera(spec, scene.cameras)
    return Camera(spec.name, scene.cameras.width, scene.cameras.height, K, np.zeros(5), R, t)


@dataclass(frozen=True, eq=False)
class Lab:
    """The simulated laboratory of one scene (render side only): the design its
    user knows (written to RUN/design.toml and RUN/plan.json) and the as-built
    truth it is rendered from (manipulator with its tolerances, markers as glued)."""
    scene: Scene
    design: Design
    built: Geometry
    markers: MarkerSet          # as glued (body frames, mm); design.markers as designed

    @classmethod
    def from_scene(cls, scene: Scene) -> "Lab":
        design = Design.from_scene(scene)
        return cls(scene, design, as_built_geometry(scene), glued_markers(scene, design.markers))

    @property
    def captures(self) -> tuple[Capture, ...]:
        return self.design.captures

    def transforms(self, capture: Capture) -> dict[str, np.ndarray]:
        """World 4x4 of every body (mm) for a capture, by the as-built kinematics."""
        pose = forward(self.built, capture.q)
        return body_transforms(self.built, capture.q, pose)

    def capture(self, cid: str) -> Capture:
        for c in self.all_captures():
            if c.id == cid:
                return c
        raise ValueError(f"unknown capture '{cid}' (known: {', '.join(c.id for c in self.all_captures())})")

    def all_captures(self) -> list[Capture]:
        return [mask_capture(self.design), *self.captures]


def mask_capture(design: Design) -> Capture:
    """The masking capture: the manipulator at home with no markers."""
    return Capture(MASK_CAPTURE, "mask", np.full(3, design.geometry.q_home), frame=0)


def _m(T: np.ndarray) -> list:
    return np.asarray(T, float).tolist()


def render_job(lab: Lab, run_dir: Path, capture_ids: list[str], camera_names: list[str],
               samples: int, blend_file: str | None = "scene.blend", markers_only: bool = False) -> dict:
    """The render job (JSON-ready) for some captures and cameras of a lab."""
    sc = lab.scene
    shp = shapes(sc, lab.built)
    specs = {c.name: c for c in sc.cameras.camera}
    for n in camera_names:
        if n not in specs:
            raise ValueError(f"unknown camera '{n}' (scene {sc.path} has: {', '.join(specs)})")
    caps = []
    for cid in capture_ids:
        c = lab.capture(cid)
        entry = {"id": c.id, "frame": c.frame, "cameras": list(camera_names),
                 "bodies": {b: _m(T) for b, T in lab.transforms(c).items()}}
        if c.kind == "mask":
            entry["hide_markers"] = True
        caps.append(entry)
    return {
        "version": 1,
        "run_dir": str(Path(run_dir).resolve()),
        "samples": samples,
        "part_samples": min(samples, sc.render.part_samples),
        "seed": sc.seed,
        "resolution": [sc.cameras.width, sc.cameras.height],
        "blend_file": blend_file,
        "write_truth": True,
        "markers_only": markers_only,
        "glints": sc.render.glints,
        "marker": {"diameter_mm": sc.markers.diameter_mm, "stem_length_mm": sc.markers.stem_length_mm,
                   "stem_diameter_mm": 3.0},
        "bodies": [{"name": b, "parent": parent_of(b), "shapes": [s.to_json() for s in shp[b]]}
                   for b in body_names()],
        "markers": [{"label": lab_, "body": body, "position_mm": p.tolist(), "normal": n.tolist()}
                    for lab_, body, p, n in zip(lab.markers.labels, lab.markers.bodies,
                                                lab.markers.local, lab.markers.normals)],
        "cameras": [{"name": n, "lens_mm": specs[n].lens_mm, "sensor_width_mm": sc.cameras.sensor_width_mm,
                     "shift_x": specs[n].shift_x, "shift_y": specs[n].shift_y,
                     "position_mm": list(specs[n].position_mm),
                     "rotation": blender_rotation(specs[n].position_mm, specs[n].target_mm).tolist(),
                     "strobe": {"radius_mm": sc.render.strobe_radius_mm, "strength": 1.0}}
                    for n in camera_names],
        "captures": caps,
    }
