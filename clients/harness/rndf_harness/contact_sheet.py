"""`docs/objects.png`: a contact sheet of procedural instances per category (matplotlib, headless)."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from mpl_toolkits.mplot3d.art3d import Poly3DCollection

from rndf_sim.objects import CATEGORIES, SPLITS, make_object

LIGHT = np.array([0.4, -0.6, 0.7]) / np.linalg.norm([0.4, -0.6, 0.7])


def _draw(ax, obj) -> None:
    mesh = obj.mesh
    tris = mesh.vertices[mesh.faces]
    shade = 0.35 + 0.65 * np.clip(mesh.face_normals @ LIGHT, 0, 1)
    colors = np.column_stack([0.55 * shade, 0.7 * shade, 0.9 * shade, np.ones_like(shade)])
    ax.add_collection3d(Poly3DCollection(tris, facecolors=colors, edgecolor="none"))
    for point in obj.keypoints.values():
        ax.scatter(*point, color="red", s=6, depthshade=False)
    centre = mesh.bounds.mean(axis=0)
    half = mesh.extents.max() / 2
    for setter, c in zip((ax.set_xlim, ax.set_ylim, ax.set_zlim), centre, strict=True):
        setter(c - half, c + half)
    ax.view_init(elev=20, azim=-60)
    ax.set_axis_off()
    ax.set_title(obj.name, fontsize=6)


def contact_sheet(path: Path, per_category: int = 8, split: str = "train") -> Path:
    fig = plt.figure(figsize=(per_category * 1.6, len(CATEGORIES) * 1.7), dpi=110)
    for row, category in enumerate(CATEGORIES):
        for col in range(per_category):
            ax = fig.add_subplot(len(CATEGORIES), per_category, row * per_category + col + 1, projection="3d")
            _draw(ax, make_object(category, SPLITS[split][col]))
    fig.tight_layout(pad=0.1)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".tmp.png")
    fig.savefig(tmp)
    tmp.replace(path)
    plt.close(fig)
    return path
