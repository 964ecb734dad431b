"""The embodiment of a design: the solids that carry its joint axes, and the freedom the kinematics leave.

A design is its joint lines and its angles at the task positions; any rigid bodies that hold the
right lines move the fingertips the same way. Body ``k`` (the one joint ``k`` turns) is built here
from capsules (a sphere is a capsule of length 0):

- ``housing<k>``: the joint's bearing, a capsule on line ``k`` spanning every attachment on that
  line (the incoming link, the outgoing links, the finger), at least ``min_housing`` long between
  its end centres (the bearing seat);
- ``link<c>``: for every child joint ``c``, a capsule from a point of line ``k`` to a point of line
  ``c``; with a bend point, two capsules ``link<c>a`` (line ``k`` to the bend) and ``link<c>b``;
- ``palm<k>``: where the tree splits (two or more children), a sphere on line ``k`` at the mean of
  the outgoing attachments;
- ``finger<i>``: where ``k`` is fingertip ``i``'s last joint, a capsule from a point of line ``k``
  to the fingertip.

The free parameters, :class:`Embodiment` (task units; along a line, the distance from the line's
reference point, its point nearest the task's centroid, so that they do not change when the task
is translated, and scale with it):

- ``t_out[n]``, ``t_in[n]``: where link ``n`` (the link into joint ``Structure.link_child[n]``)
  leaves its parent's line and arrives on its child's line;
- ``t_tip[i]``: where finger ``i`` leaves its last line;
- ``bend[n]``: link ``n``'s bend point (position-1 world coordinates, fixed in the parent body),
  NaN for a straight link.

The fingertips themselves never move, so the kinematics are those of the design by construction.
:func:`default_embodiment` is the common-normal embodiment (links along the common normals of
consecutive lines, fingers along the perpendiculars from the fingertips): the embodiment earlier
models were built with, so verdicts on it can be compared.

The solids themselves, and which pairs of them can collide: :mod:`embody.parts`.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from functools import cached_property

import numpy as np
import numpy.typing as npt

from hands_kernel.errors import InputError
from synth import dq, lines
from synth.topology import Topology

__all__ = ["Design", "Structure", "Radii", "Embodiment", "structure", "design_of", "default_embodiment",
           "PART_KINDS", "MIN_HOUSING_RADII", "DEFAULT_RADII"]

#: Part kinds, in the order a body lists its parts.
PART_KINDS = ("housing", "link", "palm", "finger")
#: Shortest housing between its end centres, in housing radii (the capsule is then 4 radii long
#: overall): a bearing shorter than about its bore cannot carry a link's bending moment.
MIN_HOUSING_RADII = 2.0
#: Radii as fractions of the task's length scale ``L`` (about half the hand's span): for a hand
#: 20 cm across, 2 mm links, 3.5 mm housings and a 6 mm palm node (aluminium rod prototypes).
DEFAULT_RADII = {"link": 0.02, "housing": 0.035, "palm": 0.06}


@dataclass(frozen=True, eq=False)
class Design:
    """What an embodiment carries: ``axes (J, 6)`` at task position 1, ``angles (M, J)``,
    ``tips (b, 3)`` the fingertip positions at task position 1, the task's ``centroid (3,)`` and
    length scale ``scale`` (task units)."""

    topology: Topology
    axes: np.ndarray
    angles: np.ndarray
    tips: np.ndarray
    centroid: np.ndarray
    scale: float

    @cached_property
    def origins(self) -> np.ndarray:
        """``(J, 3)``: each line's reference point, the point nearest the task's centroid."""
        return lines.nearest_point(self.axes, self.centroid) if len(self.axes) else np.zeros((0, 3))

    @property
    def directions(self) -> np.ndarray:
        return self.axes[:, :3]

    def point(self, joint: npt.ArrayLike, t: npt.ArrayLike) -> np.ndarray:
        """Points at parameters ``t`` along lines ``joint`` (broadcast), ``(..., 3)``."""
        j = np.asarray(joint, dtype=int)
        return self.origins[j] + np.asarray(t, float)[..., None] * self.directions[j]


def design_of(topology: Topology, axes: npt.ArrayLike, angles: npt.ArrayLike, reference_poses: npt.ArrayLike,
              targets: npt.ArrayLike, scale: float) -> Design:
    """The :class:`Design` of a candidate: ``axes (J, 6)``, ``angles (M, J)``, the task's position-1
    poses ``(b, 8)`` and every pose ``targets (b, M, 8)`` (the centroid), ``scale`` its length scale."""
    ax = np.asarray(axes, float).reshape(-1, 6)
    ax = lines.normalize(ax) if len(ax) else ax
    tips, _ = dq.to_position_quaternion(np.asarray(reference_poses, float))
    allpos, _ = dq.to_position_quaternion(np.asarray(targets, float))
    return Design(topology, ax, np.asarray(angles, float), tips, allpos.reshape(-1, 3).mean(axis=0), float(scale))


@dataclass(frozen=True, eq=False)
class Structure:
    """The parts of a topology's embodiment, without numbers (see the module docstring).

    ``link_parent``, ``link_child`` ``(P,)``: link ``n`` joins those joints' lines;
    ``finger_joint`` ``(F,)``, ``finger_tip`` ``(F,)``: finger ``n`` leaves that joint's line for
    that fingertip (0-based; fingertips on no joint have no finger); ``palms``: joints with two or
    more children; ``children[k]``.
    """

    topology: Topology
    link_parent: np.ndarray
    link_child: np.ndarray
    finger_joint: np.ndarray
    finger_tip: np.ndarray
    palms: tuple[int, ...]
    children: tuple[tuple[int, ...], ...]

    @property
    def joint_count(self) -> int:
        return self.topology.joint_count

    @property
    def link_count(self) -> int:
        return int(self.link_child.size)

    @property
    def finger_count(self) -> int:
        return int(self.finger_joint.size)


def structure(topology: Topology) -> Structure:
    J = topology.joint_count
    parent = topology.joint_parent
    kids: list[list[int]] = [[] for _ in range(J)]
    for k in range(J):
        if parent[k] >= 0:
            kids[parent[k]].append(k)
    child = np.array([k for k in range(J) if parent[k] >= 0], dtype=int)
    last = [(i, br[-1]) for i, br in enumerate(topology.branches) if br]
    return Structure(topology, link_parent=parent[child].astype(int), link_child=child,
                     finger_joint=np.array([k for _, k in last], dtype=int),
                     finger_tip=np.array([i for i, _ in last], dtype=int),
                     palms=tuple(k for k in range(J) if len(kids[k]) >= 2), children=tuple(tuple(c) for c in kids))


@dataclass(frozen=True)
class Radii:
    """Capsule radii per part class, task units (fingers have the link radius)."""

    link: float
    housing: float
    palm: float

    @classmethod
    def relative(cls, scale: float, link: float | None = None, housing: float | None = None,
                 palm: float | None = None) -> Radii:
        """Radii given as fractions of the length scale (``None``: :data:`DEFAULT_RADII`)."""
        rel: dict[str, float] = {}
        for k, given in (("link", link), ("housing", housing), ("palm", palm)):
            v = DEFAULT_RADII[k] if given is None else given
            if not (isinstance(v, (int, float)) and np.isfinite(v) and v > 0):
                raise InputError(f"--{k}-radius {v!r}: must be a positive number (a fraction of the length scale)")
            rel[k] = float(v) * scale
        return cls(**rel)

    def of(self, kind: str) -> float:
        return self.link if kind in ("link", "finger") else getattr(self, kind)


@dataclass(frozen=True, eq=False)
class Embodiment:
    """The free parameters of a design's solids (module docstring); ``name`` says where it comes
    from (``default``: the common normals; ``searched``: :func:`embody.search.search`)."""

    t_out: np.ndarray  # (P,)
    t_in: np.ndarray  # (P,)
    t_tip: np.ndarray  # (F,)
    bend: np.ndarray  # (P, 3), NaN rows: straight links
    radii: Radii
    min_housing: float
    name: str = "default"
    #: ``(J, 2)`` per joint: its housing's radius and shortest length (task units) where they differ
    #: from ``radii.housing`` and ``min_housing`` (an actuator's envelope); ``None``: none do.
    housing: np.ndarray | None = None

    def housing_radius(self, joint: int) -> float:
        return float(self.housing[joint, 0]) if self.housing is not None else self.radii.housing

    def housing_length(self, joint: int) -> float:
        return float(self.housing[joint, 1]) if self.housing is not None else self.min_housing

    def vector(self, bends: bool = False) -> np.ndarray:
        """The searched parameters as one vector: ``t_out, t_in, t_tip`` (and the bend points)."""
        parts = [self.t_out, self.t_in, self.t_tip]
        if bends:
            parts.append(self.bend.reshape(-1))
        return np.concatenate(parts)

    def with_vector(self, x: npt.ArrayLike, bends: bool = False, name: str | None = None) -> Embodiment:
        x = np.asarray(x, float)
        P, F = self.t_out.size, self.t_tip.size
        bend = x[2 * P + F:].reshape(P, 3) if bends else self.bend
        return replace(self, t_out=x[:P].copy(), t_in=x[P:2 * P].copy(), t_tip=x[2 * P:2 * P + F].copy(),
                       bend=np.array(bend, float), name=self.name if name is None else name)


def default_embodiment(design: Design, radii: Radii, min_housing: float | None = None) -> Embodiment:
    """The common-normal embodiment: link ``p -> c`` along the common normal of lines ``p`` and
    ``c`` (for parallel lines, the normal through the parent line's own attachment point: its
    incoming link's, or for a root joint its reference point), finger ``i`` along the perpendicular
    from the fingertip to its last line, housings ``min_housing`` long at least (default
    :data:`MIN_HOUSING_RADII` housing radii)."""
    st = structure(design.topology)
    P = st.link_count
    t_out, t_in = np.zeros(P), np.zeros(P)
    s, o = design.directions, design.origins
    incoming = {int(c): n for n, c in enumerate(st.link_child)}
    # Parents before children (joint index order is breadth first), so a parallel pair can use
    # its parent line's incoming attachment.
    for n in np.argsort(st.link_child, kind="stable"):
        p, c = int(st.link_parent[n]), int(st.link_child[n])
        fa, fb, _, alpha = lines.common_normal(design.axes[p], design.axes[c])
        if abs(np.sin(alpha)) < 1e-9:
            m = incoming.get(p)
            fa = o[p] + (t_in[m] if m is not None else 0.0) * s[p]
            fb = o[c] + float((fa - o[c]) @ s[c]) * s[c]
        t_out[n] = float((np.asarray(fa) - o[p]) @ s[p])
        t_in[n] = float((np.asarray(fb) - o[c]) @ s[c])
    t_tip = np.array([float((design.tips[i] - o[k]) @ s[k]) for k, i in zip(st.finger_joint, st.finger_tip)])
    return Embodiment(t_out, t_in, t_tip, np.full((P, 3), np.nan), radii,
                      MIN_HOUSING_RADII * radii.housing if min_housing is None else float(min_housing))
