"""Rigid-body algorithms of a Pinocchio model, transcribed into CasADi SX.

PyPI's ``pin`` wheels ship no ``pinocchio.casadi``, so this module reads the numeric
``pin.Model`` (joint placements, joint axes, link inertias, frames) and rebuilds the
recursive algorithms on symbols:

- forward kinematics of joints and frames,
- the world-aligned position Jacobian of a frame,
- RNEA (Featherstone, *Rigid Body Dynamics Algorithms*, Table 5.1),
- CRBA (Featherstone Table 6.2),
- ABA (Featherstone Table 7.1).

The model's rotor inertias ``model.armature`` enter as Pinocchio's do (rnea adds armature * a,
crba adds it to the diagonal, aba to the joint's articulated inertia D, so a = (M + diag(armature))^-1
(tau - h)); they are read once, when the transcription is built. The URDF's joint damping and
friction (``model.damping``, ``model.friction``) are not part of these algorithms, as in Pinocchio's
rnea/crba/aba and Crocoddyl's free forward dynamics: a damping force is the caller's to add to tau.

Conventions follow Pinocchio: spatial motion vectors are (linear, angular), expressed in
the body frame; ``liMi`` maps child coordinates to parent coordinates; gravity enters as a
fictitious upward acceleration of the base.

Every planned joint has one degree of freedom. Revolute joints (including continuous
ones, which Pinocchio stores as cos/sin) take a plain angle; prismatic joints a distance.
The expressions are kept lean: joint rotations about a coordinate axis are written with
their structural zeros, numeric placements are cleaned of round-off (|v| < 1e-15), and
motion subspaces are unit axes, so ``S^T f`` is a selection, not a product.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np
import pinocchio as pin

_CLEAN = 1e-15  # placement entries below this are round-off (e.g. rpy = -6.123e-17)


@dataclass(frozen=True)
class JointAxis:
    """A one-degree-of-freedom joint: unit axis in its own frame, revolute or prismatic."""

    axis: np.ndarray  # (3,)
    revolute: bool

    @property
    def aligned(self) -> int | None:
        """Index 0/1/2 if the axis is +x/+y/+z, else None."""
        for k in range(3):
            if abs(self.axis[k] - 1.0) < 1e-15:
                return k
        return None


def joint_axis(joint: pin.JointModel) -> JointAxis:
    """Read the axis and kind of a 1-dof Pinocchio joint (R*, RU*, RUB*, P*, PU*)."""
    name = joint.shortname()
    if joint.nv != 1:
        raise ValueError(f"joint type {name} has {joint.nv} degrees of freedom; only 1-dof joints can be planned")
    for prefix, revolute in (("JointModelRevoluteUnbounded", True), ("JointModelRUB", True),
                             ("JointModelRevoluteUnaligned", True), ("JointModelR", True),
                             ("JointModelPrismaticUnaligned", False), ("JointModelP", False)):
        if name.startswith(prefix):
            suffix = name[len(prefix):]
            if suffix in ("X", "Y", "Z"):
                axis = np.zeros(3)
                axis["XYZ".index(suffix)] = 1.0
            else:
                axis = np.asarray(joint.extract().axis, dtype=float).reshape(3)
            return JointAxis(axis / np.linalg.norm(axis), revolute)
    raise ValueError(f"joint type {name} is not supported (only revolute, continuous and prismatic joints)")


def _clean(a: np.ndarray) -> np.ndarray:
    a = np.array(a, dtype=float)
    a[np.abs(a) < _CLEAN] = 0.0
    return a


def _skew(v):
    return ca.vertcat(ca.horzcat(0, -v[2], v[1]), ca.horzcat(v[2], 0, -v[0]), ca.horzcat(-v[1], v[0], 0))


def _cross(a, b):
    return ca.vertcat(a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


def _axis_rotation(ax: JointAxis, q):
    """Rotation matrix of angle q about the joint axis (structural zeros kept when aligned)."""
    c, s = ca.cos(q), ca.sin(q)
    k = ax.aligned
    if k == 0:
        return ca.vertcat(ca.horzcat(1, 0, 0), ca.horzcat(0, c, -s), ca.horzcat(0, s, c))
    if k == 1:
        return ca.vertcat(ca.horzcat(c, 0, s), ca.horzcat(0, 1, 0), ca.horzcat(-s, 0, c))
    if k == 2:
        return ca.vertcat(ca.horzcat(c, -s, 0), ca.horzcat(s, c, 0), ca.horzcat(0, 0, 1))
    a = ca.DM(ax.axis)
    A = _skew(a)
    return ca.SX.eye(3) + s * A + (1 - c) * (A @ A)  # Rodrigues


class Transcription:
    """The numeric model read once; methods build SX expressions of planning coordinates q.

    ``model`` is the reduced Pinocchio model whose joints are exactly the planned ones.
    """

    def __init__(self, model: pin.Model):
        self.model = model
        self.nq = model.njoints - 1
        self.axes = [joint_axis(model.joints[j]) for j in range(1, model.njoints)]
        self.parents = [model.parents[j] for j in range(1, model.njoints)]  # 0 = universe
        self.placements = [(_clean(model.jointPlacements[j].rotation), _clean(model.jointPlacements[j].translation))
                           for j in range(1, model.njoints)]
        g = np.asarray(model.gravity.linear, dtype=float)
        self.base_acceleration = np.concatenate([-g, np.zeros(3)])  # a_0 = -gravity (Featherstone 5.1)
        self.inertias = []
        for j in range(1, model.njoints):
            Y = model.inertias[j]
            self.inertias.append((float(Y.mass), _clean(Y.lever), _clean(Y.inertia)))
        # 1-dof joints: one armature entry each; zeros (every URDF model) add no term to the expressions
        self.armature = [float(model.armature[model.joints[j].idx_v]) for j in range(1, model.njoints)]

    # -- kinematics ----------------------------------------------------------------------
    def _liMi(self, j: int, qj):
        """Placement of joint j's frame in its parent's: jointPlacement * exp(axis * q_j)."""
        Rp, pp = self.placements[j]
        ax = self.axes[j]
        if ax.revolute:
            return ca.DM(Rp) @ _axis_rotation(ax, qj), ca.DM(pp)
        return ca.DM(Rp), ca.DM(pp) + ca.DM(Rp @ ax.axis) * qj

    def joint_placements(self, q):
        """World placements (R, p) of every joint frame, and the local ones liMi."""
        local, world = [], []
        for j in range(self.nq):
            R, p = self._liMi(j, q[j])
            local.append((R, p))
            parent = self.parents[j] - 1
            if parent < 0:
                world.append((R, p))
            else:
                Rw, pw = world[parent]
                world.append((Rw @ R, pw + Rw @ p))
        return local, world

    def frame_placement(self, q, frame_id: int):
        """World rotation and position of a Pinocchio frame."""
        frame = self.model.frames[frame_id]
        Rf, pf = _clean(frame.placement.rotation), _clean(frame.placement.translation)
        j = frame.parentJoint - 1
        if j < 0:
            return ca.SX(ca.DM(Rf)), ca.SX(ca.DM(pf))
        _, world = self.joint_placements(q)
        Rw, pw = world[j]
        return Rw @ ca.DM(Rf), pw + Rw @ ca.DM(pf)

    def frame_position_jacobian(self, q, frame_id: int):
        """World-aligned 3 x nq Jacobian of a frame origin, column by column (no AD needed).

        Column k of an ancestor joint: axis_w x (p_frame - p_joint) if revolute, axis_w if
        prismatic; zero for joints not on the path to the frame.
        """
        frame = self.model.frames[frame_id]
        _, world = self.joint_placements(q)
        _, p = self.frame_placement(q, frame_id)
        J = ca.SX.zeros(3, self.nq)
        j = frame.parentJoint - 1
        while j >= 0:
            Rw, pw = world[j]
            ax = self.axes[j]
            axis_w = Rw[:, ax.aligned] if ax.aligned is not None else Rw @ ca.DM(ax.axis)
            J[:, j] = _cross(axis_w, p - pw) if ax.revolute else axis_w
            j = self.parents[j] - 1
        return J

    # -- spatial algebra (motion = [linear; angular], force = [force; moment]) -------------
    @staticmethod
    def _motion_to_child(R, p, m):
        """liMi.actInv(m): a parent-frame motion vector expressed in the child frame."""
        v, w = m[:3], m[3:]
        Rt = R.T
        return ca.vertcat(Rt @ (v - _cross(p, w)), Rt @ w)

    @staticmethod
    def _force_to_parent(R, p, f):
        """liMi.act(f): a child-frame force expressed in the parent frame."""
        fl = R @ f[:3]
        return ca.vertcat(fl, R @ f[3:] + _cross(p, fl))

    @staticmethod
    def _motion_cross(a, b):
        """a x b for motion vectors."""
        v, w = a[:3], a[3:]
        return ca.vertcat(_cross(w, b[:3]) + _cross(v, b[3:]), _cross(w, b[3:]))

    @staticmethod
    def _force_cross(a, f):
        """a x* f (dual cross product)."""
        v, w = a[:3], a[3:]
        return ca.vertcat(_cross(w, f[:3]), _cross(w, f[3:]) + _cross(v, f[:3]))

    def _inertia_times(self, j: int, m):
        """Spatial inertia of body j (about its frame origin) times a motion vector."""
        mass, c, Ic = self.inertias[j]
        v, w = m[:3], m[3:]
        h = mass * (v - _cross(ca.DM(c), w))
        return ca.vertcat(h, ca.DM(Ic) @ w + _cross(ca.DM(c), h))

    def _inertia_matrix(self, j: int) -> np.ndarray:
        """6 x 6 spatial inertia of body j (numeric)."""
        mass, c, Ic = self.inertias[j]
        C = np.array([[0, -c[2], c[1]], [c[2], 0, -c[0]], [-c[1], c[0], 0]])
        return np.block([[mass * np.eye(3), -mass * C], [mass * C, Ic - mass * C @ C]])

    def _subspace(self, j: int) -> np.ndarray:
        """Motion subspace S_j (6,) of a 1-dof joint in its own frame."""
        ax = self.axes[j]
        return np.concatenate([np.zeros(3), ax.axis]) if ax.revolute else np.concatenate([ax.axis, np.zeros(3)])

    def _select(self, j: int, vec6):
        """S_j^T vec6, as a selection when the axis is aligned."""
        ax = self.axes[j]
        offset = 3 if ax.revolute else 0
        if ax.aligned is not None:
            return vec6[offset + ax.aligned]
        return ca.dot(ca.DM(ax.axis), vec6[offset:offset + 3])

    def _motion_matrix_to_child(self, R, p):
        """6 x 6 matrix of liMi.actInv on motion vectors."""
        Rt = R.T
        return ca.vertcat(ca.horzcat(Rt, -Rt @ _skew(p)), ca.horzcat(ca.SX.zeros(3, 3), Rt))

    # -- dynamics --------------------------------------------------------------------------
    def rnea(self, q, v, a):
        """Inverse dynamics tau(q, v, a), recursive Newton-Euler (Featherstone Table 5.1)."""
        local, _ = self.joint_placements(q)
        vel, acc, force = [], [], []
        for j in range(self.nq):
            R, p = local[j]
            S = ca.DM(self._subspace(j))
            parent = self.parents[j] - 1
            v_parent = ca.SX.zeros(6) if parent < 0 else vel[parent]
            a_parent = ca.DM(self.base_acceleration) if parent < 0 else acc[parent]
            vj = self._motion_to_child(R, p, v_parent) + S * v[j]
            aj = self._motion_to_child(R, p, a_parent) + S * a[j] + self._motion_cross(vj, S * v[j])
            vel.append(vj)
            acc.append(aj)
            force.append(self._inertia_times(j, aj) + self._force_cross(vj, self._inertia_times(j, vj)))
        tau = [None] * self.nq
        for j in reversed(range(self.nq)):
            tau[j] = self._select(j, force[j])
            if self.armature[j]:
                tau[j] = tau[j] + self.armature[j] * a[j]
            parent = self.parents[j] - 1
            if parent >= 0:
                R, p = local[j]
                force[parent] = force[parent] + self._force_to_parent(R, p, force[j])
        return ca.vertcat(*tau)

    def crba(self, q):
        """Joint-space inertia matrix M(q), composite rigid-body algorithm (Featherstone Table 6.2)."""
        local, _ = self.joint_placements(q)
        X = [self._motion_matrix_to_child(R, p) for R, p in local]
        Ic = [ca.SX(ca.DM(self._inertia_matrix(j))) for j in range(self.nq)]
        for j in reversed(range(self.nq)):
            parent = self.parents[j] - 1
            if parent >= 0:
                Ic[parent] = Ic[parent] + X[j].T @ Ic[j] @ X[j]
        M = ca.SX.zeros(self.nq, self.nq)
        for j in range(self.nq):
            F = Ic[j] @ ca.DM(self._subspace(j))
            M[j, j] = self._select(j, F)
            if self.armature[j]:
                M[j, j] = M[j, j] + self.armature[j]
            i = j
            while self.parents[i] - 1 >= 0:
                F = X[i].T @ F
                i = self.parents[i] - 1
                M[i, j] = self._select(i, F)
                M[j, i] = M[i, j]
        return M

    def aba(self, q, v, tau):
        """Forward dynamics a(q, v, tau), articulated-body algorithm (Featherstone Table 7.1)."""
        local, _ = self.joint_placements(q)
        X = [self._motion_matrix_to_child(R, p) for R, p in local]
        vel, bias_acc, IA, pA = [], [], [], []
        for j in range(self.nq):
            S = ca.DM(self._subspace(j))
            parent = self.parents[j] - 1
            vj = S * v[j] if parent < 0 else X[j] @ vel[parent] + S * v[j]
            vel.append(vj)
            bias_acc.append(self._motion_cross(vj, S * v[j]))
            IA.append(ca.SX(ca.DM(self._inertia_matrix(j))))
            pA.append(self._force_cross(vj, self._inertia_times(j, vj)))
        U, D, u = [None] * self.nq, [None] * self.nq, [None] * self.nq
        for j in reversed(range(self.nq)):
            S = ca.DM(self._subspace(j))
            U[j] = IA[j] @ S
            D[j] = self._select(j, U[j])
            if self.armature[j]:  # Pinocchio: Dinv = 1 / (S^T IA S + armature); U = IA S unchanged
                D[j] = D[j] + self.armature[j]
            u[j] = tau[j] - self._select(j, pA[j])
            parent = self.parents[j] - 1
            if parent >= 0:
                Ia = IA[j] - (U[j] @ U[j].T) / D[j]
                pa = pA[j] + Ia @ bias_acc[j] + U[j] * (u[j] / D[j])
                IA[parent] = IA[parent] + X[j].T @ Ia @ X[j]
                pA[parent] = pA[parent] + X[j].T @ pa
        acc, qdd = [None] * self.nq, [None] * self.nq
        for j in range(self.nq):
            S = ca.DM(self._subspace(j))
            parent = self.parents[j] - 1
            a_parent = X[j] @ ca.DM(self.base_acceleration) if parent < 0 else X[j] @ acc[parent]
            a_prime = a_parent + bias_acc[j]
            qdd[j] = (u[j] - ca.dot(U[j], a_prime)) / D[j]
            acc[j] = a_prime + S * qdd[j]
        return ca.vertcat(*qdd)
