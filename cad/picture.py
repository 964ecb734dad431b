"""``parts.png``: every selected candidate's parts at task position 1, one 3D panel each, one colour a part."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

__all__ = ["draw_parts", "PREVIEW_TOLERANCE"]

#: The drawing's meshes are simplified to this fraction of the hand's length scale (the files are not).
PREVIEW_TOLERANCE = 2e-3
_LIGHT = np.array([0.3, -0.5, 0.8]) / np.linalg.norm([0.3, -0.5, 0.8])


def draw_parts(plt: Any, designs: Sequence[Any]) -> Any:
    """The figure (``plt``: a headless pyplot) of the designs (:class:`cad.files.CadDesign`)."""
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection

    from cad.geometry import to_trimesh

    n = len(designs)
    cols = min(n, 2)
    rows = -(-n // cols)
    fig = plt.figure(figsize=(5.0 * cols, 4.6 * rows))
    cmap = plt.get_cmap("tab10")
    for m, d in enumerate(designs):
        ax = fig.add_subplot(rows, cols, m + 1, projection="3d")
        tol = PREVIEW_TOLERANCE * d.hand.design.scale * d.hand.unit * 1e3
        lo, hi = np.full(3, np.inf), np.full(3, -np.inf)
        for k, part in enumerate(d.parts):
            mesh = to_trimesh(part.solid.simplify(tol))
            tri = mesh.vertices[mesh.faces]
            shade = 0.55 + 0.45 * np.abs(mesh.face_normals @ _LIGHT)
            base = np.array(cmap(k % 10)[:3])
            ax.add_collection3d(Poly3DCollection(tri, facecolors=np.clip(shade[:, None] * base, 0, 1),
                                                 edgecolors="none"))
            lo, hi = np.minimum(lo, mesh.bounds[0]), np.maximum(hi, mesh.bounds[1])
        centre, half = 0.5 * (lo + hi), 0.5 * float((hi - lo).max())
        for setter, c in zip((ax.set_xlim, ax.set_ylim, ax.set_zlim), centre):
            setter(c - half, c + half)
        ax.set_box_aspect((1, 1, 1))
        ax.set_xlabel("x mm")
        ax.set_ylabel("y mm")
        ax.set_zlabel("z mm")
        status = "pass" if not d.failures else "FAIL " + ", ".join(d.failures)
        ax.set_title(f"candidate {d.hand.id}: {len(d.parts)} parts, {status}", fontsize=9)
    fig.tight_layout()
    return fig
