"""Synthetic observations for tests and benchmarks (NOT used by calibration).

Poses a geometry (normally the as-built one, i.e. the simulated truth) at each
capture's commanded q by forward kinematics and returns its exact marker
centres, optionally with isotropic Gaussian noise.  Calibration code never
calls this: it only ever receives the :class:`Observations` it returns.
"""

from __future__ import annotations

import numpy as np

from prs_mocap.rig.bodies import body_transforms
from prs_mocap.rig.geometry import Geometry
from prs_mocap.rig.kinematics import forward
from prs_mocap.rig.markers import marker_set
from prs_mocap.rig.scene import Scene
from prs_mocap.rig.schedules import Capture

from prs_mocap.calibration.observations import Observations, from_arrays


def exact_marker_array(
    scene: Scene, geom: Geometry, captures: list[Capture]
) -> tuple[list[str], np.ndarray]:
    """(labels, (C, N, 3) mm) exact world marker centres of ``geom`` at each capture."""
    ms = marker_set(scene, geom)
    out = np.empty((len(captures), len(ms.labels), 3))
    for k, c in enumerate(captures):
        pose = forward(geom, c.q, check=False)  # level-platform start: the assembled branch
        out[k] = ms.world(body_transforms(geom, c.q, pose))
    return list(ms.labels), out


def simulate_observations(
    scene: Scene,
    geom: Geometry,
    captures: list[Capture],
    sigma: float = 0.0,
    rng: np.random.Generator | int | None = None,
    with_cov: bool | None = None,
    exact: tuple[list[str], np.ndarray] | None = None,
) -> Observations:
    """Observations of ``geom``'s markers with N(0, sigma^2) noise per coordinate (mm).

    ``with_cov`` (default: sigma > 0) attaches sigma^2 I covariances.  ``exact``
    reuses a precomputed :func:`exact_marker_array` (Monte Carlo).
    """
    labels, xyz = exact if exact is not None else exact_marker_array(scene, geom, captures)
    if sigma > 0:
        rng = np.random.default_rng(rng)
        xyz = xyz + rng.normal(0.0, sigma, xyz.shape)
    if with_cov is None:
        with_cov = sigma > 0
    cov = None
    if with_cov:
        cov = np.broadcast_to(np.eye(3) * sigma**2, xyz.shape[:2] + (3, 3))
    return from_arrays([c.id for c in captures], labels, xyz, cov)
