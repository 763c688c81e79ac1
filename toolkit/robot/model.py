"""The robot: a Pinocchio model reduced to the planned joints, and its CasADi functions."""

from __future__ import annotations

import functools
from pathlib import Path

import casadi as ca
import numpy as np
import pinocchio as pin

from .catalog import CATALOG, RobotEntry, urdf_path
from .symbolic import Transcription, joint_axis


class Robot:
    """A manipulator whose planned joints are plain 1-dof coordinates (angles or distances).

    Arrays (``lower``, ``upper``, ``velocity_limit``, ``effort_limit``, ``damping``, ``home``)
    are in planning order, which is the model's tree order of the planned joints
    (``joint_names``). Continuous joints are plain angles with infinite limits, whatever
    Pinocchio's cos/sin storage; ``to_pinocchio`` converts.
    """

    def __init__(self, name: str, urdf: Path, full_model: pin.Model, joints: list[str], ee_frame: str,
                 locked: dict[str, float], home: np.ndarray | None = None):
        self.name = name
        self.urdf = Path(urdf)
        self.full_model = full_model
        self.locked = dict(locked)
        q_ref = _configuration(full_model, locked)
        lock_ids = [j for j in range(1, full_model.njoints) if full_model.names[j] not in joints]
        self.model: pin.Model = pin.buildReducedModel(full_model, lock_ids, q_ref)
        self.joint_names: list[str] = [self.model.names[j] for j in range(1, self.model.njoints)]
        self.nq = len(self.joint_names)
        if not self.model.existFrame(ee_frame):
            raise ValueError(f"unknown frame {ee_frame!r} for ee_frame of robot {name!r}; "
                             f"frames are: {', '.join(self.frame_names)}")
        self.ee_frame = ee_frame
        joints_ = [self.model.joints[j] for j in range(1, self.model.njoints)]
        self.continuous = np.array([j.nq == 2 for j in joints_])
        lo = np.array([self.model.lowerPositionLimit[j.idx_q] for j in joints_])
        up = np.array([self.model.upperPositionLimit[j.idx_q] for j in joints_])
        self.lower = np.where(self.continuous, -np.inf, lo)
        self.upper = np.where(self.continuous, np.inf, up)
        self.velocity_limit = np.array([self.model.velocityLimit[j.idx_v] for j in joints_])
        self.effort_limit = np.array([self.model.effortLimit[j.idx_v] for j in joints_])
        self.damping = np.array([self.model.damping[j.idx_v] for j in joints_])
        self.home = np.zeros(self.nq) if home is None else np.asarray(home, dtype=float)
        self._transcription = Transcription(self.model)

    # -- construction ----------------------------------------------------------------------
    @classmethod
    def load(cls, name_or_path: str | Path, joints: list[str] | None = None, ee_frame: str | None = None,
             locked: dict[str, float] | None = None) -> "Robot":
        """Load a robot by catalogue name (``toolkit robots`` lists them) or from a URDF path.

        joints: the planned joints (default: the arm's for catalogue robots, every movable
        joint for a URDF file). locked: values of non-planned joints (e.g. Fetch's
        ``{"torso_lift_joint": 0.2}``); the others are locked at their neutral value.
        """
        entry, path = _resolve(name_or_path)
        full = pin.buildModelFromUrdf(str(path))
        movable = [full.names[j] for j in range(1, full.njoints)]
        if joints is None:
            joints = list(entry.joints) if entry else [n for n in movable if full.joints[full.getJointId(n)].nv == 1]
        joints = list(joints)
        duplicates = sorted({n for n in joints if joints.count(n) > 1})
        if duplicates:
            raise ValueError(f"joints lists {', '.join(duplicates)} more than once")
        for n in joints:
            if n not in movable:
                raise ValueError(f"unknown joint {n!r} in joints; movable joints of {path.name} are: {', '.join(movable)}")
            joint_axis(full.joints[full.getJointId(n)])  # raises for joints that are not 1-dof
        if not joints:
            raise ValueError("joints is empty: at least one joint must be planned")
        all_locked = dict(entry.locked) if entry else {}
        for n, value in (locked or {}).items():
            if n not in movable:
                raise ValueError(f"unknown joint {n!r} in locked; movable joints of {path.name} are: {', '.join(movable)}")
            if n in joints:
                raise ValueError(f"joint {n!r} is both planned (joints) and locked")
            if not np.isfinite(value):
                raise ValueError(f"locked value of {n!r} is {value}, not a finite number")
            jm = full.joints[full.getJointId(n)]
            lo, up = full.lowerPositionLimit[jm.idx_q], full.upperPositionLimit[jm.idx_q]
            if jm.nq == 1 and not lo <= value <= up:
                raise ValueError(f"locked value {value} of {n!r} is outside its limits [{lo:g}, {up:g}]")
            all_locked[n] = float(value)
        if ee_frame is None:
            ee_frame = entry.ee_frame if entry else _last_body_frame(full)
        name = str(name_or_path) if entry else path.stem
        home = None
        if entry and list(entry.joints) == joints:
            home = np.array(entry.home)
        elif entry:
            defaults = dict(zip(entry.joints, entry.home))
            order = [full.names[j] for j in range(1, full.njoints) if full.names[j] in joints]
            home = np.array([defaults.get(n, 0.0) for n in order])
        return cls(name, path, full, joints, ee_frame, all_locked, home)

    # -- coordinates -------------------------------------------------------------------------
    @property
    def frame_names(self) -> list[str]:
        return [f.name for f in self.model.frames]

    def to_pinocchio(self, q) -> np.ndarray:
        """Planning coordinates (nq,) to Pinocchio's configuration vector of the reduced model."""
        q = np.asarray(q, dtype=float).reshape(self.nq)
        parts = [[np.cos(qj), np.sin(qj)] if c else [qj] for qj, c in zip(q, self.continuous)]
        return np.concatenate(parts)

    def from_pinocchio(self, q_pin) -> np.ndarray:
        """Pinocchio's configuration vector of the reduced model to planning coordinates."""
        q_pin = np.asarray(q_pin, dtype=float)
        out = []
        for j in range(1, self.model.njoints):
            jm = self.model.joints[j]
            x = q_pin[jm.idx_q:jm.idx_q + jm.nq]
            out.append(np.arctan2(x[1], x[0]) if jm.nq == 2 else x[0])
        return np.array(out)

    def frame_id(self, frame: str | None) -> int:
        frame = self.ee_frame if frame is None else frame
        if not self.model.existFrame(frame):
            raise ValueError(f"unknown frame {frame!r} of robot {self.name!r}; frames are: {', '.join(self.frame_names)}")
        return self.model.getFrameId(frame)

    # -- symbolic functions (CasADi SX, built once per robot and cached) ------------------------
    def _q(self):
        return ca.SX.sym("q", self.nq)

    @functools.lru_cache(maxsize=None)
    def _fk(self, frame: str) -> ca.Function:
        q = self._q()
        R, p = self._transcription.frame_placement(q, self.frame_id(frame))
        return ca.Function(f"fk_{frame}", [q], [p, R], ["q"], ["p", "R"])

    def fk(self, frame: str | None = None) -> ca.Function:
        """q -> (p (3), R (3x3)): world position and rotation of a frame (default: end effector)."""
        return self._fk(self.ee_frame if frame is None else frame)

    @functools.lru_cache(maxsize=None)
    def _jacobian(self, frame: str) -> ca.Function:
        q = self._q()
        J = self._transcription.frame_position_jacobian(q, self.frame_id(frame))
        return ca.Function(f"jac_{frame}", [q], [J], ["q"], ["J"])

    def jacobian(self, frame: str | None = None) -> ca.Function:
        """q -> J (3 x nq): world-aligned Jacobian of the frame's position."""
        return self._jacobian(self.ee_frame if frame is None else frame)

    @functools.cached_property
    def _rnea(self) -> ca.Function:
        q, v, a = self._q(), ca.SX.sym("v", self.nq), ca.SX.sym("a", self.nq)
        return ca.Function("rnea", [q, v, a], [self._transcription.rnea(q, v, a)], ["q", "v", "a"], ["tau"])

    def rnea(self) -> ca.Function:
        """(q, v, a) -> tau: inverse dynamics."""
        return self._rnea

    @functools.cached_property
    def _gravity(self) -> ca.Function:
        q, zero = self._q(), ca.SX.zeros(self.nq)
        return ca.Function("gravity", [q], [self._transcription.rnea(q, zero, zero)], ["q"], ["g"])

    def gravity(self) -> ca.Function:
        """q -> g: generalised gravity torque."""
        return self._gravity

    @functools.cached_property
    def _mass_matrix(self) -> ca.Function:
        q = self._q()
        return ca.Function("mass_matrix", [q], [self._transcription.crba(q)], ["q"], ["M"])

    def mass_matrix(self) -> ca.Function:
        """q -> M (nq x nq): joint-space inertia matrix (CRBA)."""
        return self._mass_matrix

    @functools.cached_property
    def _aba(self) -> ca.Function:
        q, v, tau = self._q(), ca.SX.sym("v", self.nq), ca.SX.sym("tau", self.nq)
        return ca.Function("aba", [q, v, tau], [self._transcription.aba(q, v, tau)], ["q", "v", "tau"], ["a"])

    def aba(self) -> ca.Function:
        """(q, v, tau) -> a: forward dynamics (ABA)."""
        return self._aba

    # -- reporting ---------------------------------------------------------------------------------
    def summary(self) -> str:
        p, _ = self.fk()(self.home)
        n_locked = self.full_model.njoints - 1 - self.nq
        set_values = ", ".join(f"{k}={v:g}" for k, v in self.locked.items())
        lines = [f"robot {self.name}: {self.nq} planned joints, end effector {self.ee_frame!r}",
                 f"  model file: {self.urdf}",
                 f"  locked joints: {n_locked}" + (f" ({set_values}; the others at neutral)" if set_values else ""),
                 f"  {'joint':<24}{'lower':>9}{'upper':>9}{'vel':>8}{'effort':>9}{'damping':>9}{'home':>8}"]
        for k, n in enumerate(self.joint_names):
            lines.append(f"  {n:<24}{self.lower[k]:>9.4g}{self.upper[k]:>9.4g}{self.velocity_limit[k]:>8.4g}"
                         f"{self.effort_limit[k]:>9.4g}{self.damping[k]:>9.4g}{self.home[k]:>8.3g}")
        lines.append(f"  end effector at home: ({', '.join(f'{x:.4f}' for x in np.array(p).ravel())}) m")
        return "\n".join(lines)

    def __repr__(self) -> str:
        return f"Robot({self.name!r}, nq={self.nq}, ee_frame={self.ee_frame!r})"


def _resolve(name_or_path) -> tuple[RobotEntry | None, Path]:
    key = str(name_or_path)
    if key in CATALOG:
        return CATALOG[key], urdf_path(CATALOG[key])
    path = Path(key).expanduser()
    if path.suffix == ".urdf" or "/" in key or path.exists():
        if not path.is_file():
            raise FileNotFoundError(f"URDF file not found: {path}")
        return None, path
    raise ValueError(f"unknown robot {key!r}; known robots: {', '.join(CATALOG)} (or give a path to a .urdf file)")


def _configuration(model: pin.Model, values: dict[str, float]) -> np.ndarray:
    """Neutral configuration with the given 1-dof joints set (continuous ones as cos/sin)."""
    q = pin.neutral(model)
    for name, value in values.items():
        joint = model.joints[model.getJointId(name)]
        if joint.nq == 1:
            q[joint.idx_q] = value
        elif joint.nq == 2 and joint.nv == 1:
            q[joint.idx_q:joint.idx_q + 2] = np.cos(value), np.sin(value)
        else:
            raise ValueError(f"joint {name!r} has {joint.nq} coordinates; only 1-dof joints can be locked at a value")
    return q


def _last_body_frame(model: pin.Model) -> str:
    bodies = [f.name for f in model.frames if f.type == pin.FrameType.BODY]
    return bodies[-1] if bodies else model.frames[-1].name
