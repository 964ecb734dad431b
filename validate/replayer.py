"""Compiled MuJoCo models of a task's hand, into which candidates' designs are written in place.

For every candidate and task position ``k``, the candidate's joint angles (``angles[n, k, :]``,
the solutions of Eq. 8) are set in a compiled MuJoCo model of the hand (simgen),
``mj_kinematics`` runs, and each fingertip site's pose is compared with the task pose
(:func:`site_errors`, the numbers of :func:`synth.dq.pose_error`): position error in task
units, orientation error in radians. MuJoCo is the oracle here: it shares no code with synth's
forward kinematics.

No model is compiled per candidate. The residuals come from one compiled batch model holding
a few copies of simgen's model of the hand (display geometry removed), into which each
candidate's joint lines are written in place, several candidates per ``mj_kinematics`` call
(:meth:`Replayer._batch_model`); that is what makes validating the 65,536 candidates of an
``s = 4`` hand a matter of seconds (``binary-hands bench replay`` measures it against compiling
a model per candidate). The recorded motions (:meth:`Replayer.trace`) run on simgen's full
model, redesigned in place by :class:`simgen.DesignMapping`; the tests check that both paths
give the same residuals.
"""

from __future__ import annotations

import sys
from collections.abc import Iterable

import numpy as np
import numpy.typing as npt

from synth import dq, lines
from synth.motion import motion_angles
from synth.task import Task
from validate.tolerance import Tolerance
from validate.trace import Trace

__all__ = ["BATCH_HANDS", "PROGRESS_MIN", "Replayer", "site_errors"]

#: Hand copies in the batch model (candidates per kinematics call times task positions).
#: Measured on an s = 4 hand (16,384 candidates): 24 copies 0.44 s (+0.11 s to compile),
#: 48 copies 0.34 s (+0.20 s), 96 copies 0.34 s (+0.79 s): 48 it is.
BATCH_HANDS = 48
#: Progress bar from this many candidates on (shown only on a terminal).
PROGRESS_MIN = 2000


class Replayer:
    """Compiled MuJoCo models of the task's hand, redesigned in place per candidate.

    ``model`` is simgen's full model (:func:`simgen.build_model`, redesigned by
    :class:`simgen.DesignMapping`: traces, recordings); the batch model of
    :meth:`fingertip_errors` is built on first use. ``axes0``: ``(J, 6)`` the design the
    models are compiled with (any candidate: every call writes its own design).
    """

    def __init__(self, task: Task, axes0):
        import mujoco

        import simgen

        self.mujoco = mujoco
        self.task = task
        self.topology = task.topology
        self.reference = np.ascontiguousarray(task.reference_poses)
        self.model = simgen.build_model(self.topology, np.asarray(axes0, float), self.reference,
                                        task.poses, collision=False, name="replay")
        self.data = mujoco.MjData(self.model)
        self.mapping = simgen.DesignMapping(self.model, self.topology)
        self.joint_ids = np.asarray(self.mapping.joint_ids, dtype=int)
        self.qpos_adr = np.asarray(self.mapping.qpos_addresses, dtype=int)
        self.site_ids = np.asarray(self.mapping.site_ids, dtype=int)
        self._axes0 = np.asarray(axes0, float)
        self._batch: dict[int, tuple] = {}  # candidates per call -> (model, data, index arrays)
        tR, tt = dq.to_rotation_translation(np.swapaxes(task.poses, 0, 1))  # (M, b, 3, 3), (M, b, 3)
        self._target_pos, self._target_R = tt, tR.reshape(tt.shape[:-1] + (9,))

    def apply(self, axes: npt.ArrayLike) -> None:
        """Write design ``axes`` ``(J, 6)`` into the compiled model (all fields: simgen's mapping)."""
        self.mapping.apply(self.model, axes, self.reference)

    def site_poses(self, axes: npt.ArrayLike, angles: npt.ArrayLike) -> np.ndarray:
        """Fingertip site poses ``(F, b, 8)`` of one design ``(J, 6)`` at joint angles ``(F, J)``."""
        self.apply(axes)
        return _raw_to_dq(self._raw_fixed(np.asarray(angles, float)))

    def _raw_fixed(self, angles) -> np.ndarray:
        """``(F, b, 12)`` site positions and rotation matrices of the current design at ``angles (F, J)``."""
        d = self.data
        out = np.empty((len(angles), len(self.site_ids), 12))
        d.qpos[:] = 0.0
        for f, a in enumerate(angles):
            d.qpos[self.qpos_adr] = a
            self.mujoco.mj_kinematics(self.model, d)
            out[f, :, :3] = d.site_xpos[self.site_ids]
            out[f, :, 3:] = d.site_xmat[self.site_ids]
        return out

    def prepare(self, count: int) -> None:
        """Build the batch model for validating ``count`` candidates now (else on first use)."""
        self._batch_model(self._per_call(count))

    def _per_call(self, count: int) -> int:
        return max(1, min(int(count), BATCH_HANDS // max(self.task.position_count, 1)))

    def _batch_model(self, per_call: int):
        """The batch model: ``per_call * M`` copies of the hand, without display geometry.

        Copy ``c * M + k`` (names prefixed ``h<copy>_``) holds candidate ``c`` of a call at task
        position ``k``, so one ``mj_kinematics`` call computes ``per_call`` candidates at every
        position. Each copy is simgen's model of the hand (:func:`simgen.model_xml`, full
        precision) minus its geoms and target sites: bodies, joints and fingertip sites are
        unchanged, and ``mj_kinematics`` would otherwise spend two thirds of its time placing
        geoms that no residual reads. Compile time grows faster than linearly with the number of
        copies, hence :data:`BATCH_HANDS`.
        """
        if per_call in self._batch:
            return self._batch[per_call]
        import re
        import xml.etree.ElementTree as ET

        import simgen

        mujoco = self.mujoco
        topo, task = self.topology, self.task
        M, J, b = task.position_count, topo.joint_count, topo.fingertip_count
        root = ET.fromstring(simgen.model_xml(topo, self._axes0, self.reference, task.poses, name="batch"))
        for el in list(root.iter()):
            for ch in list(el):
                if ch.tag == "geom" or (ch.tag == "site" and not ch.get("name", "").startswith("tip")):
                    el.remove(ch)
        world = root.find("worldbody")
        if world is None:  # simgen always writes one; a missing one is a bug there, not input
            raise RuntimeError("simgen.model_xml wrote no <worldbody>")
        hand = list(world)
        for ch in hand:
            world.remove(ch)
        H = per_call * M
        # Each copy is the hand's text with every (non-empty) name prefixed "h<copy>_": editing
        # the text once per copy costs far less than a deep copy of its elements.
        text = "".join(ET.tostring(ch, encoding="unicode") for ch in hand)
        named = re.compile(r'(?<![\w:-])name="([^"]+)"')
        world.append(ET.Comment("hands"))
        xml = ET.tostring(root, encoding="unicode").replace(
            "<!--hands-->", "".join(named.sub(rf'name="h{h}_\1"', text) for h in range(H)), 1)
        m = mujoco.MjModel.from_xml_string(xml)
        d = mujoco.MjData(m)
        name2id = mujoco.mj_name2id
        JOINT, SITE = mujoco.mjtObj.mjOBJ_JOINT, mujoco.mjtObj.mjOBJ_SITE
        # For every model joint: candidate slot in the call, task position, joint index.
        cand = np.empty(m.njnt, int)
        pos = np.empty(m.njnt, int)
        joint = np.empty(m.njnt, int)
        for h in range(H):
            for k in range(J):
                q = name2id(m, JOINT, f"h{h}_j{k}")
                cand[q], pos[q], joint[q] = h // M, h % M, k
        if not np.array_equal(m.jnt_qposadr, np.arange(m.njnt)):
            raise RuntimeError("batch model: hinge joints expected to have consecutive qpos addresses")
        # The copies' joints come copy after copy in one order (the hand's tree order): a call's
        # joint fields are then its candidates' lines in that order, repeated per position.
        order = joint[:J]
        copy = np.repeat(np.arange(H), J)
        if not (np.array_equal(cand, copy // M) and np.array_equal(pos, copy % M)
                and np.array_equal(joint, np.tile(order, H))):
            raise RuntimeError("batch model: the copies' joints are expected copy after copy, in one order")
        sites = np.array([[name2id(m, SITE, f"h{h}_tip{i + 1}") for i in range(b)] for h in range(H)], int)
        entry = (m, d, order, sites.reshape(-1))
        self._batch[per_call] = entry
        return entry

    def _raw_batch(self, axes, angles, progress=None, per_call: int | None = None) -> np.ndarray:
        """``(N, M, b, 12)`` site positions and rotation matrices for designs ``axes (N, J, 6)``
        at angles ``(N, M, J)``: the fast in-place path.

        All candidates of a task share the fingertip sites (the task's position-1 poses,
        compiled in); a design changes only what kinematics reads of the joints, ``jnt_axis``
        and ``jnt_pos``, written for every copy at once. ``jnt_pos`` is the point of each line
        nearest the origin: any point of the line gives the same motion (simgen's anchors are
        chosen for display), and this one stays at the task's scale.
        """
        N, M = angles.shape[:2]
        b = self.topology.fingertip_count
        C = per_call or self._per_call(N)
        m, d, order, sites = self._batch_model(C)
        J = order.size
        # The joints in the model's order, the candidates padded to whole calls (a short last
        # call repeats its last candidate): each call copies C rows, broadcast over positions.
        calls = -(-N // C)
        pad = np.minimum(np.arange(calls * C), N - 1)
        anchor = lines.point_on_line(axes[pad][:, order])  # (calls C, J, 3)
        direction = _normalize(axes[pad][:, order, :3])
        q_all = angles[pad][:, :, order]  # (calls C, M, J)
        # Cached views: attribute access on MjModel/MjData costs more than small kinematics.
        jnt_pos, jnt_axis = m.jnt_pos.reshape(C, M, J, 3), m.jnt_axis.reshape(C, M, J, 3)
        qpos = d.qpos.reshape(C, M, J)
        site_xpos, site_xmat = d.site_xpos, d.site_xmat
        # The fingertip sites are usually the model's sites in order: a slice, not a gather.
        lo = int(sites[0]) if sites.size else 0
        ordered = bool(np.array_equal(sites, np.arange(lo, lo + sites.size)))
        sl = slice(lo, lo + sites.size)
        kin = self.mujoco.mj_kinematics
        out = np.empty((N, M, b, 12))
        for c in range(calls):
            n0 = c * C
            jnt_pos[:] = anchor[n0:n0 + C, None]
            jnt_axis[:] = direction[n0:n0 + C, None]
            qpos[:] = q_all[n0:n0 + C]
            kin(m, d)
            k = min(C, N - n0)
            xp, xm = (site_xpos[sl], site_xmat[sl]) if ordered else (site_xpos[sites], site_xmat[sites])
            out[n0:n0 + k, ..., :3] = xp.reshape(C, M, b, 3)[:k]
            out[n0:n0 + k, ..., 3:] = xm.reshape(C, M, b, 9)[:k]
            if progress is not None:
                progress.update(k)
        return out

    def _errors(self, raw) -> tuple[np.ndarray, np.ndarray]:
        return site_errors(raw, self._target_pos, self._target_R)

    def fingertip_errors(self, axes: npt.ArrayLike, angles: npt.ArrayLike, chunk: int = 4096,
                         progress: bool | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Residuals of designs ``axes`` ``(N, J, 6)`` at their angles ``(N, M, J)``.

        Returns ``(position_error, orientation_error)``, each ``(N, b, M)``.
        """
        axes, angles = np.asarray(axes, float), np.asarray(angles, float)
        N = angles.shape[0]
        return self.block_errors(((axes[s:s + chunk], angles[s:s + chunk]) for s in range(0, N, chunk)), N,
                                 progress)

    def block_errors(self, blocks: Iterable[tuple[np.ndarray, np.ndarray]], count: int,
                     progress: bool | None = None) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`fingertip_errors` of ``count`` designs given block by block, ``(axes, angles)``
        each (blocks of 4,096 give the same numbers as one call): a compact candidates file
        then never holds every flat design at once."""
        M, b = self.task.position_count, self.topology.fingertip_count
        pos = np.empty((count, b, M))
        rot = np.empty((count, b, M))
        bar = _progress(count) if progress is not False else None
        per_call = self._per_call(count)
        start = 0
        try:
            for axes, angles in blocks:
                stop = start + angles.shape[0]
                p, r = self._errors(self._raw_batch(np.asarray(axes, float), np.asarray(angles, float), bar,
                                                    per_call))  # (n, M, b)
                pos[start:stop] = np.swapaxes(p, 1, 2)
                rot[start:stop] = np.swapaxes(r, 1, 2)
                start = stop
        finally:
            if bar is not None:
                bar.close()
        if start != count:
            raise ValueError(f"block_errors: the blocks hold {start} designs, not {count}")
        return pos, rot

    def trace(self, candidate_id: int, axes: npt.ArrayLike, angles: npt.ArrayLike, frames: int,
              tol: Tolerance, mjcf_xml: str = "") -> Trace:
        """Replay one candidate along the smooth motion and record everything (:class:`Trace`)."""
        mujoco = self.mujoco
        m, d = self.model, self.data
        axes = np.asarray(axes, float)
        phase, qpos, task_frame = motion_angles(angles, frames)
        self.apply(axes)
        F, J, b = len(phase), self.topology.joint_count, self.topology.fingertip_count
        nb = m.nbody - 1  # the world body does not move
        xpos, xquat = np.empty((F, nb, 3)), np.empty((F, nb, 4))
        axis = np.empty((F, J, 3))
        anchors = np.empty((F, J, 3))
        raw = np.empty((F, b, 12))
        d.qpos[:] = 0.0
        # The frames' raw MuJoCo fields first, converted together after the loop (the same
        # element-wise arithmetic as frame by frame, without numpy's per-call cost per frame).
        for f in range(F):
            d.qpos[self.qpos_adr] = qpos[f]
            mujoco.mj_kinematics(m, d)
            xpos[f], xquat[f] = d.xpos[1:], d.xquat[1:]
            axis[f], anchors[f] = d.xaxis[self.joint_ids], d.xanchor[self.joint_ids]
            raw[f, :, :3] = d.site_xpos[self.site_ids]
            raw[f, :, 3:] = d.site_xmat[self.site_ids]
        body_poses = dq.from_position_quaternion(xpos, xquat)
        joint_axes = np.concatenate([axis, np.cross(anchors, axis)], axis=-1)
        tips = _raw_to_dq(raw)
        targets = self.task.poses
        at_task = np.flatnonzero(task_frame >= 0)
        pe, oe = dq.pose_error(tips[at_task], np.swapaxes(targets, 0, 1)[task_frame[at_task]])
        tip_pos, _ = dq.to_position_quaternion(tips)
        tgt_pos, _ = dq.to_position_quaternion(targets)  # (b, M, 3)
        dist = np.linalg.norm(tip_pos[:, :, None, :] - tgt_pos[None], axis=-1).min(axis=2)
        body_names = [m.body(i).name for i in range(1, m.nbody)]
        return Trace(
            candidate_id=int(candidate_id),
            times=phase - 1.0,
            phase=phase,
            task_frame=task_frame,
            qpos=qpos,
            body_names=body_names,
            body_poses=body_poses,
            joint_names=[f"j{k}" for k in range(J)],
            joint_bodies=[m.body(int(m.jnt_bodyid[j])).name for j in self.joint_ids],
            joint_axes=joint_axes,
            joint_anchors=anchors,
            fingertip_poses=tips,
            targets=targets,
            position_error=pe,
            orientation_error=oe,
            distance_to_target=dist,
            mjcf_xml=mjcf_xml,
            links=self.links(),
            passed=bool((pe <= tol.position).all() and (oe <= tol.orientation).all()),
        )

    def links(self) -> list:
        """Link segments of the current design, each ``(body_name, (2, 3) end points)``.

        Read from simgen's model (its documented capsules ``link<c>``, along the common normal
        from a joint's line to its child ``c``'s line, and ``finger<i>``, from the last line to
        fingertip ``i``), so that recordings draw the links where the MJCF has them. Every body
        frame is the world frame at the reference configuration, so the points are both.
        """
        mujoco = self.mujoco
        m = self.model
        out = []
        for g in range(m.ngeom):
            name = m.geom(g).name
            if not (name.startswith("link") or name.startswith("finger")):
                continue
            R = np.empty(9)
            mujoco.mju_quat2Mat(R, m.geom_quat[g])
            half = m.geom_size[g, 1] * R.reshape(3, 3)[:, 2]
            out.append((m.body(int(m.geom_bodyid[g])).name, np.stack([m.geom_pos[g] - half, m.geom_pos[g] + half])))
        return out


def site_errors(raw: np.ndarray, target_pos: np.ndarray,
                target_R: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Position and orientation errors of site poses against targets.

    ``raw``: ``(..., 12)`` site position ``(3,)`` then row-major rotation matrix ``(9,)`` (MuJoCo's
    ``site_xpos``, ``site_xmat``); ``target_pos`` ``(..., 3)``, ``target_R`` ``(..., 9)`` broadcast
    against it. Returns ``(position_error, angle)`` ``(...)``: the same numbers as
    :func:`synth.dq.pose_error` (tested), computed on the matrices MuJoCo returns:
    ``|R_a - R_b|_F = 2 sqrt(2) sin(theta / 2)`` for a relative rotation by ``theta``, which is as
    accurate as the quaternion form for small angles and saves converting millions of matrices.
    """
    dp = raw[..., :3] - target_pos
    dr = raw[..., 3:] - target_R
    pos = np.sqrt(np.einsum("...i,...i->...", dp, dp))
    diff = np.sqrt(np.einsum("...i,...i->...", dr, dr))
    return pos, 2.0 * np.arcsin(np.minimum(diff / (2.0 * np.sqrt(2.0)), 1.0))


def _normalize(v) -> np.ndarray:
    return v * (1.0 / np.sqrt(np.sum(v * v, axis=-1, keepdims=True)))


def _raw_to_dq(raw: np.ndarray) -> np.ndarray:
    R = raw[..., 3:].reshape(raw.shape[:-1] + (3, 3))
    return dq.from_rotation_translation(R, raw[..., :3])


def _progress(total: int):
    if total < PROGRESS_MIN:
        return None
    from tqdm import tqdm

    # disable=None: tqdm shows the bar on a terminal only, so CI logs stay clean.
    return tqdm(total=total, unit="cand", desc="validating", file=sys.stderr, disable=None, leave=False)
