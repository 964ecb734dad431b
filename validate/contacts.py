"""MuJoCo's contacts along a design's motion: the collision sweep of a built simulation model.

The model's explicit contact pairs (:mod:`simgen.sim`: exactly the pairs and stretches the
embodiment's certificate covers) are checked by ``mj_collision`` at every frame of the smooth
motion the replay validates (``frames`` per segment), with a contact margin of ``horizon`` L so
that MuJoCo reports the distance of every pair nearer than that: the penetrating contacts, the
first of them, and the smallest clearance with its pair.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
import numpy.typing as npt

from embody.sweep import DEFAULT_FRAMES  # MuJoCo sweeps the frames the embodiment's certificate samples
from synth.motion import motion_angles

if TYPE_CHECKING:  # for annotations only
    import mujoco

    from simgen.sim import SimModel

__all__ = ["CollisionResult", "collision_sweep", "DEFAULT_FRAMES", "DEFAULT_HORIZON"]

#: Clearance horizon relative to the length scale: MuJoCo reports every pair nearer than it with
#: its distance (the smallest is the clearance); farther pairs cannot set the minimum unless none
#: is nearer, which is then reported as the horizon (a lower bound, ``clearance_is_bound``).
DEFAULT_HORIZON = 0.1


@dataclass(frozen=True)
class CollisionResult:
    """MuJoCo's sweep of the built model: ``contact_frames`` with a penetrating contact, the
    ``first_contact`` (frame, geoms, bodies, depth), the smallest clearance (metres) and its pair."""

    frames: int
    contact_frames: tuple
    first_contact: dict | None
    min_clearance: float
    clearance_is_bound: bool
    closest: tuple

    @property
    def self_collision(self) -> bool:
        return bool(self.contact_frames)



def collision_sweep(model: mujoco.MjModel, sim: SimModel, angles: npt.ArrayLike,
                    frames: int = DEFAULT_FRAMES, horizon: float | None = None) -> CollisionResult:
    """MuJoCo's contacts between the model's contact pairs along the smooth motion (``angles``
    ``(M, J)`` joint-index order; the same path as the timed motion, module docstring)."""
    import mujoco

    H = (DEFAULT_HORIZON if horizon is None else horizon) * sim.scale
    _, qpos, _ = motion_angles(angles, frames)
    adr = sim.qpos_address
    # The margin goes in through MuJoCo's contact override: per-geom margins written after
    # compilation are ignored by the mid-phase (its bounding boxes were built with the compiled
    # margins). The override also replaces solver parameters, which a kinematic sweep never uses.
    saved = model.opt.o_margin, model.opt.enableflags
    model.opt.o_margin = H
    model.opt.enableflags = saved[1] | mujoco.mjtEnableBit.mjENBL_OVERRIDE
    d = mujoco.MjData(model)
    contact_frames: list[int] = []
    first: dict[str, object] | None = None
    best = np.inf
    best_pair: tuple[str, ...] = ()
    try:
        for f, q in enumerate(qpos):
            d.qpos[adr] = q
            mujoco.mj_kinematics(model, d)
            mujoco.mj_collision(model, d)
            n = d.ncon
            if not n:
                continue
            dist = d.contact.dist[:n]
            i = int(np.argmin(dist))
            g1, g2 = int(d.contact.geom1[i]), int(d.contact.geom2[i])
            if dist[i] < best:
                best = float(dist[i])
                best_pair = (model.geom(g1).name, model.geom(g2).name)
            if dist[i] < 0:
                contact_frames.append(f)
                if first is None:
                    first = {"frame": f, "geoms": [model.geom(g1).name, model.geom(g2).name],
                             "bodies": [model.body(model.geom_bodyid[g1]).name, model.body(model.geom_bodyid[g2]).name],
                             "depth": float(-dist[i])}
    finally:
        model.opt.o_margin, model.opt.enableflags = saved
    bound = not np.isfinite(best)
    return CollisionResult(len(qpos), tuple(contact_frames), first, float(H if bound else best), bound, best_pair)


