"""The run directory (docs/architecture.md, "The run directory"): every path of RUN is named here
once, so stages ask ``RunDir(run).estimated_cameras`` instead of joining
strings by hand (kubric keeps its file I/O in one module the same way).
Stdlib only; the render child (blender/) builds its few output paths from
the job's ``run_dir`` itself.

Render side (knows the truth): ``scene_toml``, ``jobs``, ``truth``.  Analysis
inputs: ``renders``, ``design_toml``, ``plan_json``.  Analysis outputs:
``cameras``, ``reconstruction``, ``results``; stage marks in ``stages``.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

__all__ = ["RunDir"]


@dataclass(frozen=True)
class RunDir:
    """Named paths of one run directory (nothing is created or read here)."""

    root: Path

    def __init__(self, root: str | os.PathLike):
        object.__setattr__(self, "root", Path(root))

    def __fspath__(self) -> str:
        return os.fspath(self.root)

    # ------------------------------------------------------------- render side
    @property
    def scene_toml(self) -> Path:
        """The resolved scene, copied in (render side only)."""
        return self.root / "scene.toml"

    @property
    def jobs(self) -> Path:
        return self.root / "jobs"

    def job(self, name: str) -> Path:
        """RUN/jobs/<name>.json: a render job (holds as-built matrices: render side only)."""
        return self.jobs / f"{name}.json"

    @property
    def truth(self) -> Path:
        """Ground truth: read only by evaluation, tests and explicit ``--cameras/--markers
        truth``."""
        return self.root / "truth"

    @property
    def truth_cameras(self) -> Path:
        return self.truth / "cameras.json"

    @property
    def truth_parameters(self) -> Path:
        return self.truth / "parameters.json"

    @property
    def truth_poses(self) -> Path:
        return self.truth / "poses.json"

    @property
    def truth_markers_dir(self) -> Path:
        return self.truth / "markers"

    def truth_markers(self, capture: str) -> Path:
        return self.truth_markers_dir / f"{capture}.json"

    def truth_visibility(self, capture: str) -> Path:
        return self.truth / "visibility" / f"{capture}.json"

    # --------------------------------------------------------- analysis inputs
    @property
    def design_toml(self) -> Path:
        """The scene as its user knows it."""
        return self.root / "design.toml"

    @property
    def plan_json(self) -> Path:
        """The captures with their commanded q."""
        return self.root / "plan.json"

    @property
    def renders(self) -> Path:
        return self.root / "renders"

    def render_dir(self, capture: str) -> Path:
        return self.renders / capture

    def render(self, capture: str, camera: str) -> Path:
        """RUN/renders/<capture>/<camera>.exr: float32 radiance."""
        return self.render_dir(capture) / f"{camera}.exr"

    # -------------------------------------------------------- analysis outputs
    @property
    def cameras(self) -> Path:
        return self.root / "cameras"

    @property
    def estimated_cameras(self) -> Path:
        """From the wand wave and the L-frame (a camera file, docs/user-guide.md)."""
        return self.cameras / "estimated.json"

    @property
    def camera_report(self) -> Path:
        return self.cameras / "report.json"

    @property
    def camera_covariance(self) -> Path:
        """The estimated cameras' covariance (cameras/covariance_file.py)."""
        return self.cameras / "covariance.json"

    @property
    def reconstruction(self) -> Path:
        return self.root / "reconstruction"

    def reconstructed(self, capture: str) -> Path:
        """RUN/reconstruction/<capture>.json: labelled 3D markers."""
        return self.reconstruction / f"{capture}.json"

    def frames(self, capture: str) -> Path:
        """RUN/reconstruction/frames/<capture>.npz: labelled per-frame points."""
        return self.reconstruction / "frames" / f"{capture}.npz"

    @property
    def masks(self) -> Path:
        """Per-camera masks of stray blobs from the masking capture."""
        return self.reconstruction / "masks.json"

    @property
    def cameras_used(self) -> Path:
        """Which cameras the reconstructions were made with (stamp)."""
        return self.reconstruction / "cameras_used.json"

    @property
    def import_source(self) -> Path:
        """What a C3D import came from (``prs-mocap import-c3d``)."""
        return self.reconstruction / "source.json"

    @property
    def results(self) -> Path:
        return self.root / "results"

    def parameters(self, method: str) -> Path:
        """RUN/results/parameters_<method>.json."""
        return self.results / f"parameters_{method}.json"

    def skipped(self, method: str) -> Path:
        """RUN/results/skipped_<method>.json: why a method gave no parameters."""
        return self.results / f"skipped_{method}.json"

    @property
    def evaluation(self) -> Path:
        return self.results / "evaluation.json"

    @property
    def timings(self) -> Path:
        return self.results / "timings.json"

    @property
    def prediction(self) -> Path:
        return self.results / "prediction.json"

    @property
    def report_md(self) -> Path:
        return self.results / "report.md"

    @property
    def report_html(self) -> Path:
        return self.results / "report.html"

    @property
    def figures(self) -> Path:
        return self.results / "figures"

    def trial_c3d(self, capture: str) -> Path:
        return self.results / "trials" / f"{capture}.c3d"

    @property
    def markers_c3d(self) -> Path:
        return self.results / "markers.c3d"

    @property
    def anipose_cameras(self) -> Path:
        return self.results / "cameras_anipose.toml"

    @property
    def stages(self) -> Path:
        return self.root / ".stages"

    def stage_mark(self, stage: str) -> Path:
        """RUN/.stages/<stage>: left when a stage of `run`/`analyse` completes."""
        return self.stages / stage.replace(" ", "_").replace("(", "").replace(")", "")
