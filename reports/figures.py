"""Report figures (PNG, matplotlib Agg): camera layout, IR frames, residuals, parameter errors."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from prs_mocap.common.atomic import atomic_path  # noqa: E402
from prs_mocap.reconstruction.blobs import BlobConfig, detect_blobs  # noqa: E402
from prs_mocap.cameras.model import Camera  # noqa: E402


def _save(fig, path: Path) -> Path:
    try:
        with atomic_path(path, suffix=".png") as tmp:
            fig.savefig(tmp, dpi=110, bbox_inches="tight")
    finally:
        plt.close(fig)
    return path


def camera_layout(
    cams: list[Camera],
    markers: dict[str, np.ndarray],
    path: Path,
    truth_cams: list[Camera] | None = None,
) -> Path:
    """3D view of the camera centres and optical axes with the manipulator's markers (mm);
    the box in the data's proportions (the report's 3D view is the interactive one)."""
    fig = plt.figure(figsize=(8.5, 6.5))
    ax = fig.add_subplot(projection="3d")
    for c in cams:
        C = c.center
        axis = c.R[2] * 400.0
        ax.plot(*zip(C, C + axis), color="tab:blue", lw=1)
        ax.scatter(*C, color="tab:blue", s=25)
        ax.text(*C, f" {c.name}", fontsize=7)
    if truth_cams:
        T = np.array([c.center for c in truth_cams])
        ax.scatter(T[:, 0], T[:, 1], T[:, 2], marker="x", color="k", s=20, label="truth centres")
    if markers:
        groups: dict[str, list] = {}
        for lab, p in markers.items():
            groups.setdefault(lab.split(".")[0].rstrip("0123456789"), []).append(p)
        for g, pts in groups.items():
            pts = np.array(pts)
            ax.scatter(pts[:, 0], pts[:, 1], pts[:, 2], s=8, label=g)
    P = np.array([c.center for c in cams] + list(markers.values()))
    ax.set_box_aspect(tuple(np.maximum(np.ptp(P, axis=0), 1.0)))
    ax.set_xlabel("x (mm)")
    ax.set_ylabel("y (mm)")
    ax.set_zlabel("z (mm)")
    ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(0.0, 1.0))
    ax.set_title("Cameras (estimated) and reconstructed markers")
    return _save(fig, path)


def ir_frames(
    images: dict[str, np.ndarray],
    cams: list[Camera],
    markers: dict[str, np.ndarray],
    blob_cfg: BlobConfig,
    path: Path,
    title: str,
) -> Path:
    """One IR image per camera with detected blobs (o) and reprojected markers (+)."""
    n = len(cams)
    cols = 4 if n > 3 else n
    rows = int(np.ceil(n / cols))
    fig, axes = plt.subplots(rows, cols, figsize=(3.3 * cols, 2.6 * rows), squeeze=False)
    X = np.array(list(markers.values())) if markers else np.zeros((0, 3))
    for ax, cam in zip(axes.flat, cams):
        img = images.get(cam.name)
        ax.set_xticks([])
        ax.set_yticks([])
        ax.set_title(cam.name, fontsize=8)
        if img is None:
            ax.text(0.5, 0.5, "no image", ha="center", transform=ax.transAxes)
            continue
        ax.imshow(np.clip(img, 0, 1) ** 0.5, cmap="gray", vmin=0, vmax=1)
        b = detect_blobs(np.clip(img, 0, 1).astype(np.float32), blob_cfg)
        ax.scatter(b.x, b.y, s=30, facecolors="none", edgecolors="tab:orange", lw=0.7)
        if len(X):
            uv = cam.project(X)
            ok = cam.in_image(uv)
            ax.scatter(uv[ok, 0], uv[ok, 1], marker="+", s=14, color="tab:cyan", lw=0.6)
    for ax in list(axes.flat)[n:]:
        ax.axis("off")
    fig.suptitle(title + "   (o detected blobs, + reprojected markers)", fontsize=9)
    return _save(fig, path)


def histogram(values: dict[str, np.ndarray], path: Path, xlabel: str, title: str) -> Path:
    fig, ax = plt.subplots(figsize=(5.5, 3.2))
    for name, v in values.items():
        v = np.asarray(v, float)
        if v.size:
            ax.hist(v, bins=30, alpha=0.6, label=f"{name} (n={v.size})")
    ax.set_xlabel(xlabel)
    ax.set_ylabel("count")
    ax.set_title(title)
    ax.legend(fontsize=7)
    return _save(fig, path)


def parameter_errors(rows: list[tuple[str, float, float | None]], path: Path, title: str) -> Path:
    """Horizontal error bars: (name, error, standard error or None), mm."""
    fig, ax = plt.subplots(figsize=(6, 0.22 * len(rows) + 1.2))
    y = np.arange(len(rows))
    err = np.array([r[1] for r in rows])
    se = np.array([r[2] if r[2] is not None else 0.0 for r in rows])
    ax.errorbar(err, y, xerr=se, fmt="o", ms=3, capsize=2)
    ax.axvline(0, color="k", lw=0.6)
    ax.set_yticks(y)
    ax.set_yticklabels([r[0] for r in rows], fontsize=6)
    ax.invert_yaxis()
    ax.set_xlabel("estimate - truth (mm), bars: 1 standard error")
    ax.set_title(title)
    return _save(fig, path)


def contact_sheet(images: dict[str, np.ndarray], path: Path, title: str, cols: int = 4) -> Path:
    """The raw IR views of one capture side by side (gamma 0.5 so dark parts show)."""
    names = list(images)
    rows = int(np.ceil(len(names) / cols))
    fig, axes = plt.subplots(rows, cols, figsize=(2.6 * cols, 2.05 * rows), squeeze=False)
    for ax in axes.flat:
        ax.axis("off")
    for ax, n in zip(axes.flat, names):
        ax.imshow(np.clip(images[n], 0, 1) ** 0.5, cmap="gray", vmin=0, vmax=1)
        ax.set_title(n, fontsize=7)
    fig.suptitle(title, fontsize=8)
    fig.subplots_adjust(wspace=0.03, hspace=0.15)
    return _save(fig, path)
