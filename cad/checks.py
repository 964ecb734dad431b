"""The checks every CAD output passes before it is written (docs/CONVENTIONS.md, Section 20).

- **Watertight**: every part's mesh is a closed 2-manifold (``trimesh``'s ``is_watertight``).
- **Mass**: the certified solids' mesh volumes times the density against MuJoCo's compiled
  ``body_mass`` of the passive simulation model of the same embodiment (:func:`sim_reference`,
  built as ``physics`` builds it, without actuators so that every housing has its volume's mass).
  MuJoCo sums the capsules of a body, counting their overlaps (a link inside a housing, a palm
  sphere around its links) twice or more, where the mesh is their union: on the worked example
  the union is 4 to 6 % lighter. The overlaps are measured apart from the meshes
  (:func:`overlap_factor`: points drawn uniformly inside each capsule, each weighed by one over
  the number of the body's capsules holding it, the exact capsule tests of :mod:`embody.capsules`),
  and the check is that the meshes' total mass is MuJoCo's total times that factor within
  :data:`MASS_TOLERANCE`; the raw ratio to MuJoCo's mass is reported beside it.
- **MuJoCo reads the meshes**: the assembly model (the STL files as mesh assets) compiles, and
  each body's mass MuJoCo computes from its mesh is the mesh's own volume times the density.
- **Pads**: each fingertip pad's centre, fitted to the pad's surface vertices, is the task's
  fingertip position at task position 1 within :data:`PAD_TOLERANCE` metres.
- **Collisions along the motion** (:func:`collision_sweep`): at every frame of the motion
  (:func:`synth.motion.motion_angles`), the exact distance between the meshes of every pair of
  parts that are not parent and child (``manifold3d``'s ``min_gap``; overlap where the meshes'
  intersection has volume), with the body poses from MuJoCo's ``mj_kinematics``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from cad import geometry as geo

__all__ = ["MASS_TOLERANCE", "PAD_TOLERANCE", "Collision", "sim_reference", "pad_centre", "pad_errors",
           "collision_sweep", "body_poses", "overlap_factor", "OVERLAP_SAMPLES"]

#: Relative difference accepted between the meshes' mass of the hand and MuJoCo's, its overlaps
#: taken out (the faceting takes 0.2 % of a cylinder and 0.6 % of a sphere at 64 facets, the overlap
#: estimate's sampling error ~0.1 %).
MASS_TOLERANCE = 0.01
#: Points drawn per capsule to measure the overlaps (deterministic: a fixed seed).
OVERLAP_SAMPLES = 8_000
#: Largest distance (m) between a pad's fitted centre and its fingertip.
PAD_TOLERANCE = 1e-6


def sim_reference(task, hand, density: float):
    """``(SimModel, MjModel)``: the passive simulation model of ``hand``'s embodiment at ``density``."""
    from simgen.options import SimOptions, task_unit
    from simgen.sim import compile_sim, sim_model

    sim = sim_model(task.topology, hand.axes, task.reference_poses, task.poses, hand.angles,
                    options=SimOptions.make(density=density), unit=task_unit(task), scale=task.length_scale,
                    name=f"cad_{hand.id}", embodiment=hand.embodiment, actuators=None)
    return sim, compile_sim(sim.xml)


def overlap_factor(a: np.ndarray, b: np.ndarray, r: np.ndarray, samples: int = OVERLAP_SAMPLES,
                   seed: int = 0) -> float:
    """The union's volume over the sum of the capsules' volumes, for capsules ``a, b (N, 3)``,
    ``r (N,)``: the mean over points drawn uniformly in each capsule (by rejection from its box) of
    one over the number of capsules holding the point, weighed by the capsules' volumes."""
    from embody.capsules import segment_distance
    from embody.parts import capsule_volume

    rng = np.random.default_rng(seed)
    vol = capsule_volume(r, np.linalg.norm(b - a, axis=1))
    weights = np.zeros(len(r))
    for n in range(len(r)):
        lo, hi = np.minimum(a[n], b[n]) - r[n], np.maximum(a[n], b[n]) + r[n]
        pts = np.zeros((0, 3))
        while len(pts) < samples:
            x = lo + (hi - lo) * rng.random((4 * samples, 3))
            d = segment_distance(x, x, a[n], b[n]).distance
            pts = np.concatenate([pts, x[d <= r[n]]])
        pts = pts[:samples]
        inside = segment_distance(pts[:, None], pts[:, None], a[None], b[None]).distance <= r[None]
        weights[n] = float(np.mean(1.0 / inside.sum(axis=1)))
    return float((vol * weights).sum() / vol.sum())


def pad_centre(vertices: np.ndarray, tip: np.ndarray, outward: np.ndarray, radius: float) -> np.ndarray:
    """The centre of the sphere fitted (least squares) to the vertices of a pad's outer cap: those
    more than ``0.75 radius`` beyond the fingertip along ``outward`` and within ``1.5 radius`` of it
    (no other solid of the finger reaches there: the finger's own end is ``radius / 1.5``)."""
    v = np.asarray(vertices, float)
    rel = v - tip
    cap = v[(rel @ outward > 0.75 * radius) & (np.linalg.norm(rel, axis=1) < 1.5 * radius)]
    if len(cap) < 4:
        return np.full(3, np.nan)
    A = np.column_stack([2.0 * (cap - tip), np.ones(len(cap))])
    sol, *_ = np.linalg.lstsq(A, ((cap - tip) ** 2).sum(axis=1), rcond=None)
    return tip + sol[:3]


def pad_errors(hand, parts, meshes, tips_m: np.ndarray) -> dict:
    """``{fingertip index: |fitted pad centre - tips_m[i]|}`` (metres) from the parts' meshes (mm)."""
    from cad.parts import PAD_RADII

    p = hand.parts
    r = PAD_RADII * hand.embodiment.radii.link * hand.unit * 1e3
    out = {}
    for part, mesh in zip(parts, meshes):
        for i, centre in part.pads.items():
            n = p.name.index(f"finger{i + 1}")
            u = p.b[n] - p.a[n]
            norm = np.linalg.norm(u)
            u = u / norm if norm > 0 else np.array([0.0, 0.0, 1.0])
            fitted = pad_centre(mesh.vertices, centre, u, r)
            out[i] = float(np.linalg.norm(fitted * 1e-3 - tips_m[i]))
    return out


def body_poses(model, order: list[int], qpos: np.ndarray) -> np.ndarray:
    """``(F, J, 4, 4)``: every body's pose (mm) at the frames ``qpos (F, J)`` (joint-index order)."""
    import mujoco

    data = mujoco.MjData(model)
    ids = [mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, f"b{k}") for k in order]
    adr = [int(model.jnt_qposadr[mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, f"j{k}")]) for k in order]
    out = np.zeros((len(qpos), len(order), 4, 4))
    for f, q in enumerate(qpos):
        data.qpos[adr] = q[order]
        mujoco.mj_kinematics(model, data)
        out[f, :, :3, :3] = data.xmat[ids].reshape(-1, 3, 3)
        out[f, :, :3, 3] = data.xpos[ids] * 1e3
        out[f, :, 3, 3] = 1.0
    return out


@dataclass(frozen=True)
class Collision:
    """The sweep's result: ``clearance`` (mm, the smallest mesh distance of a checked pair along the
    motion, capped at ``horizon``; 0 where two meshes overlap), ``pair`` (part names), ``frame``,
    ``overlaps`` (``(frame, name, name)`` of every checked pair whose meshes overlap), ``pairs``
    (the checked pairs), ``frames`` (in the sweep), ``evaluated`` (mesh distances computed)."""

    clearance: float
    pair: tuple[str, str]
    frame: int
    overlaps: tuple
    pairs: tuple
    frames: int
    evaluated: int
    horizon: float

    @property
    def collides(self) -> bool:
        return bool(self.overlaps)


def _primitive_bound(prims_i, prims_j, Ti, Tj) -> float:
    """A lower bound on the distance of two parts: their capsules' and pads' (the mesh of each lies
    inside them, polygons inscribed in their circles), at poses ``Ti``, ``Tj``."""
    from embody.capsules import segment_distance

    ai, bi = prims_i[0] @ Ti[:3, :3].T + Ti[:3, 3], prims_i[1] @ Ti[:3, :3].T + Ti[:3, 3]
    aj, bj = prims_j[0] @ Tj[:3, :3].T + Tj[:3, 3], prims_j[1] @ Tj[:3, :3].T + Tj[:3, 3]
    d = segment_distance(ai[:, None], bi[:, None], aj[None], bj[None]).distance
    return float((d - prims_i[2][:, None] - prims_j[2][None]).min())


def collision_sweep(parts, parent: np.ndarray, poses: np.ndarray, horizon: float) -> Collision:
    """The checked pairs' mesh distances along the motion (module docstring). Exact and cheap: the
    capsule bound of every pair at every frame orders the work; meshes are measured in that order
    until the next bound exceeds the smallest mesh distance found (``min_gap`` within it), and every
    pair-frame whose bound is not positive is measured for overlap."""
    J = len(parts)
    pairs = [(i, j) for i in range(J) for j in range(i + 1, J) if parent[i] != j and parent[j] != i]
    bounds = []
    for f in range(poses.shape[0]):
        for i, j in pairs:
            bounds.append((_primitive_bound(parts[i].primitives, parts[j].primitives, poses[f, i], poses[f, j]),
                           f, i, j))
    bounds.sort()
    best, where, overlaps, evaluated = horizon, (-1, -1, -1), [], 0
    for bound, f, i, j in bounds:
        if bound >= best and bound > 0:
            break
        mi, mj = geo.transformed(parts[i].solid, poses[f, i]), geo.transformed(parts[j].solid, poses[f, j])
        evaluated += 1
        gap = float(mi.min_gap(mj, best)) if bound < best else best
        # min_gap is 0 where the meshes touch or one holds the other: the intersection's volume tells
        # an overlap from a touch.
        if gap <= 0.0 and (mi ^ mj).volume() > 0.0:
            overlaps.append((f, parts[i].name, parts[j].name))
        if gap < best or (gap <= 0.0 and where[0] < 0):
            best, where = gap, (f, i, j)
    names = (parts[where[1]].name, parts[where[2]].name) if where[0] >= 0 else ("", "")
    return Collision(float(best), names, int(where[0]), tuple(sorted(overlaps)),
                     tuple((parts[i].name, parts[j].name) for i, j in pairs), int(poses.shape[0]), evaluated,
                     float(horizon))
