"""Render jobs: everything Blender needs, solved beforehand by rig/ (docs/architecture.md).

A job is data: body world matrices per capture from the as-built forward
kinematics at the commanded q, marker layout in the body frames, body shapes,
and the cameras as drawn ([camera_tolerances], rig/drawn_cameras.py) as Blender
parameters, lens polynomial included.  The schema is documented in
``blender/job.py``.  Units: mm; jobs are in the base frame (the truth files in
the world frame, lab/truth_export.py).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from prs_mocap.common.errors import UsageError
from prs_mocap.cameras.model import Camera
from prs_mocap.rig.bodies import body_names, body_transforms, parent_of, shapes
from prs_mocap.rig.as_built import as_built_geometry, glued_markers
from prs_mocap.rig.cameras import opencv_camera
from prs_mocap.rig.design import MASK_CAPTURE, Design
from prs_mocap.rig.drawn_cameras import drawn_by_name
from prs_mocap.rig.geometry import Geometry
from prs_mocap.rig.kinematics import forward
from prs_mocap.rig.markers import MarkerSet
from prs_mocap.rig.scene import CameraSpec, Scene
from prs_mocap.rig.schedules import Capture


def nominal_camera(spec: CameraSpec, scene: Scene) -> Camera:
    """The camera a scene specifies, in the OpenCV convention (prs_mocap.rig.cameras)."""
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
    markers: MarkerSet  # as glued (body frames, mm); design.markers as designed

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
        raise UsageError(
            f"unknown capture '{cid}' (known: {', '.join(c.id for c in self.all_captures())})"
        )

    def all_captures(self) -> list[Capture]:
        return [mask_capture(self.design), *self.captures]


def mask_capture(design: Design) -> Capture:
    """The masking capture: the manipulator at home with no markers."""
    return Capture(MASK_CAPTURE, "mask", np.full(3, design.geometry.q_home), frame=0)


def _m(T: np.ndarray) -> list:
    return np.asarray(T, float).tolist()


# blender/job.py DEFAULT_DARK_RADIANCE: the renderer's level for the default sensor
RENDER_DARK_RADIANCE = 0.004


def dark_radiance(sc: Scene) -> float:
    """The render jobs' dark_radiance: half the radiance under which the scene's sensor
    never simulates a pixel at its blob floor (SensorModel.dark_radiance; 0.0081 for
    the default sensor), at most the renderer's 0.004 (the level the default scenes'
    renders were made with), 0 for a noise-free sensor (every pixel counts)."""
    from prs_mocap.reconstruction.capture import (
        sensor_and_blobs,
    )  # the reconstruction stack, only when a job is written

    sensor, blobs = sensor_and_blobs(sc)
    return min(RENDER_DARK_RADIANCE, 0.5 * sensor.dark_radiance(blobs.frame_floor()))


def render_job(
    lab: Lab,
    run_dir: Path,
    capture_ids: list[str],
    camera_names: list[str],
    samples: int,
    blend_file: str | None = "scene.blend",
    markers_only: bool = False,
) -> dict:
    """The render job (JSON-ready) for some captures and cameras of a lab."""
    sc = lab.scene
    shp = shapes(sc, lab.built)
    drawn = drawn_by_name(sc)  # the cameras as built, not as specified
    for n in camera_names:
        if n not in drawn:
            raise UsageError(f"unknown camera '{n}' (scene {sc.path} has: {', '.join(drawn)})")
    caps = []
    for cid in capture_ids:
        c = lab.capture(cid)
        entry = {
            "id": c.id,
            "frame": c.frame,
            "cameras": list(camera_names),
            "bodies": {b: _m(T) for b, T in lab.transforms(c).items()},
        }
        if c.kind == "mask":
            entry["hide_markers"] = True
        caps.append(entry)
    return {
        "version": 1,
        "run_dir": str(Path(run_dir).resolve()),
        "samples": samples,
        "part_samples": min(samples, sc.render.part_samples),
        "dark_radiance": dark_radiance(sc),
        "seed": sc.seed,
        "resolution": [sc.cameras.width, sc.cameras.height],
        "blend_file": blend_file,
        "write_truth": True,
        "markers_only": markers_only,
        "glints": sc.render.glints,
        "marker": {
            "diameter_mm": sc.markers.diameter_mm,
            "stem_length_mm": sc.markers.stem_length_mm,
            "stem_diameter_mm": 3.0,
        },
        "bodies": [
            {"name": b, "parent": parent_of(b), "shapes": [s.to_json() for s in shp[b]]}
            for b in body_names()
        ],
        "markers": [
            {"label": lab_, "body": body, "position_mm": p.tolist(), "normal": n.tolist()}
            for lab_, body, p, n in zip(
                lab.markers.labels, lab.markers.bodies, lab.markers.local, lab.markers.normals
            )
        ],
        "cameras": [drawn[n].job_entry(sc.render.strobe_radius_mm) for n in camera_names],
        "captures": caps,
    }
