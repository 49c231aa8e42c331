"""Independent oracles the tests and the benchmarks share: the Pinocchio twin of a chain, and
the geometry of a tool's straight-line move.

Pinocchio is imported when a twin is made, so that importing this module needs only numpy.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np


def pin_twin(robot, urdf: str | Path | None = None):
    """The same chain in Pinocchio: joints off the chain locked at zero, armature copied.

    Returns (model, data, tip frame id, q_to_pin) — q_to_pin maps our joint angles to
    Pinocchio's configuration (a continuous joint is (cos q, sin q) there)."""
    import pinocchio as pin

    model = pin.buildModelFromUrdf(str(urdf or robot.urdf_path))
    keep = set(robot.joint_names)
    lock = [model.getJointId(name) for name in list(model.names)[1:] if name not in keep]
    if lock:
        model = pin.buildReducedModel(model, lock, pin.neutral(model))
    assert [model.names[i] for i in range(1, model.njoints)] == robot.joint_names
    model.armature = np.asarray(robot.armature, dtype=float)
    data = model.createData()
    fid = model.getFrameId(robot.tip_link)
    neutral = pin.neutral(model)

    def q_to_pin(q):
        return pin.integrate(model, neutral, np.asarray(q, dtype=float))

    return model, data, fid, q_to_pin


class PinFK:
    """The tool's pose by Pinocchio: the independent oracle for where the arm really is."""

    def __init__(self, robot):
        import pinocchio as pin

        self.pin = pin
        self.model, self.data, self.fid, self.to_pin = pin_twin(robot)
        self.nq_of = [self.model.joints[i].nq for i in range(1, self.model.njoints)]

    def __call__(self, q) -> np.ndarray:
        self.pin.framesForwardKinematics(self.model, self.data, self.to_pin(q))
        return self.data.oMf[self.fid].homogeneous.copy()

    def many(self, Q) -> np.ndarray:
        return np.array([self(q) for q in Q])

    def from_pin(self, qp) -> np.ndarray:
        out, k = [], 0
        for nq in self.nq_of:  # a continuous joint is (cos, sin) in Pinocchio
            out.append(qp[k] if nq == 1 else np.arctan2(qp[k + 1], qp[k]))
            k += nq
        return np.array(out)


def line_metrics(T: np.ndarray, start: np.ndarray, end: np.ndarray) -> dict:
    """Poses T (K x 4 x 4) of a tool meant to move on the straight line from pose `start` to
    pose `end` with its orientation held: the largest distance from the segment (m), the
    final position and orientation errors (m, rad), the largest turn from the start (rad)."""
    from tvude.host.motion.trajectory import so3_log

    a, b = start[:3, 3], end[:3, 3]
    L = np.linalg.norm(b - a)
    u = (b - a) / L
    p = T[:, :3, 3]
    s = np.clip((p - a) @ u, 0, L)
    dev = np.linalg.norm(p - (a + s[:, None] * u), axis=1)
    return {"dev": float(dev.max()), "end_pos": float(np.linalg.norm(p[-1] - b)),
            "end_rot": float(np.linalg.norm(so3_log(end[:3, :3].T @ T[-1, :3, :3]))),
            "rot": float(max(np.linalg.norm(so3_log(start[:3, :3].T @ R))
                             for R in T[:, :3, :3]))}
