"""Solids of the printable parts: capsules as manifold meshes, unioned per body, with bores, pockets and pads.

Every solid here is a :class:`manifold3d.Manifold` in millimetres, in the world frame at task
position 1 (docs/CONVENTIONS.md, Section 20). A capsule is a cylinder between its end centres and a
sphere at each end, with :data:`SEGMENTS` facets around (the polygon inscribed in the circle: its
volume is ``sin(2 pi / n) n / (2 pi)`` of the round solid's, 0.998 at 64; the geodesic sphere's
0.994); a part is the union of its body's capsules (:func:`union`), then the cuts of :mod:`cad.parts`.
"""

from __future__ import annotations

from collections.abc import Sequence

import manifold3d as mf
import numpy as np
import numpy.typing as npt
import trimesh

__all__ = ["SEGMENTS", "capsule", "sphere", "cylinder", "box", "union", "subtract", "to_trimesh", "frame_to",
           "transformed"]

#: Facets around every round solid (a multiple of 4: the geodesic sphere's own rule).
SEGMENTS = 64


def frame_to(direction: npt.ArrayLike) -> np.ndarray:
    """``(3, 3)``: a rotation taking the local ``z`` axis onto the unit ``direction``."""
    d = np.asarray(direction, float)
    d = d / np.linalg.norm(d)
    helper = np.array([1.0, 0.0, 0.0]) if abs(d[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    x = np.cross(helper, d)
    x /= np.linalg.norm(x)
    return np.column_stack([x, np.cross(d, x), d])


def _placed(m: mf.Manifold, rotation: np.ndarray, origin: npt.ArrayLike) -> mf.Manifold:
    return m.transform(np.column_stack([rotation, np.asarray(origin, float)]))


def sphere(centre: npt.ArrayLike, radius: float) -> mf.Manifold:
    c = np.asarray(centre, float)
    return mf.Manifold.sphere(float(radius), SEGMENTS).translate((float(c[0]), float(c[1]), float(c[2])))


def cylinder(a: npt.ArrayLike, b: npt.ArrayLike, radius: float) -> mf.Manifold:
    """The cylinder of ``radius`` from ``a`` to ``b`` (flat ends)."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    length = float(np.linalg.norm(b - a))
    return _placed(mf.Manifold.cylinder(length, float(radius), -1.0, SEGMENTS), frame_to(b - a), a)


def capsule(a: npt.ArrayLike, b: npt.ArrayLike, radius: float) -> mf.Manifold:
    """The capsule of ``radius`` with end centres ``a`` and ``b`` (a sphere where they coincide)."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    if np.linalg.norm(b - a) <= 1e-9 * max(float(radius), 1e-300):
        return sphere(0.5 * (a + b), radius)
    return union([cylinder(a, b, radius), sphere(a, radius), sphere(b, radius)])


def box(centre: npt.ArrayLike, rotation: np.ndarray, size: npt.ArrayLike) -> mf.Manifold:
    """The box of full ``size (3,)`` along the columns of ``rotation``, centred on ``centre``."""
    v = np.asarray(size, float)
    s = (float(v[0]), float(v[1]), float(v[2]))
    return _placed(mf.Manifold.cube(s, True), np.asarray(rotation, float), centre)


def union(solids: Sequence[mf.Manifold]) -> mf.Manifold:
    return mf.Manifold.batch_boolean(list(solids), mf.OpType.Add) if len(solids) > 1 else solids[0]


def subtract(solid: mf.Manifold, cuts: Sequence[mf.Manifold]) -> mf.Manifold:
    return mf.Manifold.batch_boolean([solid, *cuts], mf.OpType.Subtract) if cuts else solid


def transformed(solid: mf.Manifold, matrix: np.ndarray) -> mf.Manifold:
    """``solid`` moved by the rigid ``matrix (4, 4)`` (millimetres)."""
    return solid.transform(np.asarray(matrix, float)[:3, :4])


def to_trimesh(solid: mf.Manifold) -> trimesh.Trimesh:
    """The manifold's triangle mesh (float64 vertices) as a trimesh."""
    m = solid.to_mesh64() if hasattr(solid, "to_mesh64") else solid.to_mesh()
    v = np.asarray(m.vert_properties, float)[:, :3]
    f = np.asarray(m.tri_verts, dtype=np.int64)
    return trimesh.Trimesh(vertices=v, faces=f, process=True)
