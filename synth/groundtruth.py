"""Random ground-truth designs and the tasks they perform (built by forward kinematics).

A ground-truth task is exact by construction: random joint axes, random position-1 fingertip
poses, random joint angles, and positions 2.. computed with Eq. (1). The synthesis must find
the ground-truth design among its candidates. Used by tests, benchmarks, the built-in
examples and sweep families.
"""

from __future__ import annotations

from collections.abc import Iterable

import numpy as np

from synth import dq, lines
from synth.kinematics import fingertip_poses
from synth.task import task_dict
from synth.topology import Topology, parse

__all__ = ["random_lines", "random_design", "ground_truth_task"]


def random_lines(rng: np.random.Generator, shape: int | tuple[int, ...] = (),
                 point_range: float = 10.0) -> np.ndarray:
    """Lines through a point uniform in ``[-r, r]^3`` with a uniformly random direction."""
    shape = tuple(shape) if isinstance(shape, (tuple, list)) else (shape,)
    d = rng.normal(size=shape + (3,))
    c = rng.uniform(-point_range, point_range, size=shape + (3,))
    return lines.from_point_direction(c, d)


def random_design(topology: Topology, rng: np.random.Generator, positions: int = 3,
                  point_range: float = 10.0,
                  angle_range: float = 2.0) -> tuple[np.ndarray, np.ndarray]:
    """Random axes ``(J, 6)`` and angles ``(M, J)`` (row 0 zero) for ``topology``."""
    J = topology.joint_count
    axes = random_lines(rng, (J,), point_range)
    angles = np.zeros((positions, J))
    angles[1:] = rng.uniform(-angle_range, angle_range, size=(positions - 1, J))
    return axes, angles


def ground_truth_task(topology: Topology | str, seed: int = 0, positions: int = 3,
                      point_range: float = 10.0, angle_range: float = 2.0,
                      fixed_joints: Iterable[int] = (),
                      tip_range: float | None = None) -> tuple[dict, np.ndarray, np.ndarray]:
    """A random exact task for ``topology``: ``(task_json, axes (J, 6), angles (M, J))``.

    ``fixed_joints``: joint indices whose ground-truth axes are written into the task's
    ``fixed_axes`` (pre-designed joints). ``tip_range``: the spread of the fingertips' position-1
    poses (default ``point_range``); fingertips far beyond the axes put most designs' link feet
    inside the fingertips' bounding box, so that most share one ``size`` (a clustered task).
    """
    topo = topology if isinstance(topology, Topology) else parse(topology)
    rng = np.random.default_rng(seed)
    axes, angles = random_design(topo, rng, positions, point_range, angle_range)
    ref = dq.random(rng, (topo.fingertip_count,),
                    translation_scale=point_range if tip_range is None else tip_range)
    poses = fingertip_poses(topo, axes[None], angles, ref[None])  # (M, b, 8)
    poses = np.swapaxes(poses, 0, 1)
    task = task_dict(topo, poses, fixed_axes={k: axes[k] for k in fixed_joints})
    return task, axes, angles
