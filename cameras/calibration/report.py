"""The camera calibration's results (RUN/cameras/report.json) as small dataclasses,
each section filled where it is computed: the wand wave and the bundle by
``wand.calibrate_wand``, the L-frame by ``wand._apply_lframe``, the held-out
lengths by ``wand.calibrate_cameras``, the capture list and masks by the stage.
``to_json()`` gives the file's layout (keys in a fixed order; optional keys
appear once set).  Units: mm, px."""

from __future__ import annotations

from dataclasses import dataclass, field

__all__ = ["WandReport", "BundleReport", "LFrameReport", "CameraCalibrationReport"]


def _set(d: dict, **kw) -> dict:
    """d with the keyword items that are not None appended (in order)."""
    d.update({k: v for k, v in kw.items() if v is not None})
    return d


@dataclass
class WandReport:
    """The wand wave: its length (mm), frames given and used in the bundle, the
    length error of the reconstructed wand (mean, RMS, mm), the smallest principal
    spread of the wand positions (mm); held-out frames' lengths, the captures and
    the per-camera count of static masks once known."""

    length_mm: float
    frames: int
    frames_used: int
    length_error_mean_mm: float | None
    length_error_rms_mm: float | None
    smallest_principal_spread_mm: float
    held_out: dict | None = None
    captures: list[str] | None = None
    static_masks: dict[str, int] | None = None

    def to_json(self) -> dict:
        return _set(
            {
                "length_mm": self.length_mm,
                "frames": self.frames,
                "frames_used": self.frames_used,
                "length_error_mean_mm": self.length_error_mean_mm,
                "length_error_rms_mm": self.length_error_rms_mm,
                "smallest_principal_spread_mm": self.smallest_principal_spread_mm,
            },
            held_out=self.held_out,
            captures=self.captures,
            static_masks=self.static_masks,
        )


@dataclass
class BundleReport:
    """The wand bundle adjustment: reprojection RMS (px) over its observations, the
    fixed root camera, the last outlier iteration (gate px, views dropped, labels
    swapped, function evaluations); with_lframe: the joint bundle with the L-frame."""

    rms_px: float
    observations: int
    root_camera: str
    iteration: int
    gate_px: float
    dropped: int
    swapped: int
    nfev: int
    with_lframe: dict | None = None

    def to_json(self) -> dict:
        return _set(
            {
                "rms_px": self.rms_px,
                "observations": self.observations,
                "root_camera": self.root_camera,
                "iteration": self.iteration,
                "gate_px": self.gate_px,
                "dropped": self.dropped,
                "swapped": self.swapped,
                "nfev": self.nfev,
            },
            with_lframe=self.with_lframe,
        )


@dataclass
class LFrameReport:
    """The L-frame that set the world frame: markers known and points triangulated,
    the fitted scale (and its error, %), the residual RMS (mm) and residuals (n, 3)
    of its markers in the world frame, whether it joined the bundle."""

    markers: int
    points_reconstructed: int
    scale: float
    scale_error_percent: float
    rms_mm: float
    residuals_mm: list
    in_bundle: bool

    def to_json(self) -> dict:
        return {
            "markers": self.markers,
            "points_reconstructed": self.points_reconstructed,
            "scale": self.scale,
            "scale_error_percent": self.scale_error_percent,
            "rms_mm": self.rms_mm,
            "residuals_mm": self.residuals_mm,
            "in_bundle": self.in_bundle,
        }


@dataclass
class CameraCalibrationReport:
    """cameras: one dict per camera (frames, image_rms_px, world_rms_mm, fx, fy, cx,
    cy, k1, k2); spanning_tree: camera names in the order the initialisation
    reached them; warnings (shared with WandCalibration.warnings); lframe: None
    when there was no L-frame (cameras in the root camera's frame)."""

    cameras: list[dict]
    wand: WandReport
    bundle: BundleReport
    spanning_tree: list[str]
    warnings: list[str] = field(default_factory=list)
    lframe: LFrameReport | None = None

    def to_json(self) -> dict:
        return {
            "cameras": self.cameras,
            "wand": self.wand.to_json(),
            "bundle": self.bundle.to_json(),
            "spanning_tree": self.spanning_tree,
            "warnings": self.warnings,
            "lframe": None if self.lframe is None else self.lframe.to_json(),
        }
