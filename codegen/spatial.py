"""Spatial algebra on twists and wrenches in the paper's convention, V = (ω, v), F = (m, f).

The algorithms work on pairs of 3-vectors rather than 6x6 matrices: each operation is written
the way it costs least, because every operation ends up as a firmware cycle. Entries may be
numbers or CasADi SX; SX simplifies products with the exact zeros and ones that snapped,
axis-aligned geometry leaves, so sparse geometry gives short generated code.

Notation (Lynch & Park, Modern Robotics): a transform T = (R, p) gives the pose of a child
frame in its parent; ``Ad_T`` maps twists from child to parent coordinates, ``ad_V`` is the
Lie bracket (``ad_V W = [V, W]``).
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

Vec = ca.SX  # a 3x1 column (numbers are promoted)


def cross(a, b) -> ca.SX:
    return ca.cross(ca.SX(a), ca.SX(b))


def rotation_about(axis: np.ndarray, q: ca.SX) -> ca.SX:
    """R = e^{[a] q} (Rodrigues), written out for coordinate axes so no operation is wasted."""
    return rotation_cos_sin(axis, ca.cos(q), ca.sin(q))


def rotation_cos_sin(axis: np.ndarray, c, s) -> ca.SX:
    """`rotation_about` from the angle's cosine and sine."""
    for k in range(3):
        for sign in (1.0, -1.0):
            if np.array_equal(axis, sign * np.eye(3)[k]):
                i, j = (k + 1) % 3, (k + 2) % 3
                R = ca.SX.eye(3)
                R[i, i], R[j, j] = c, c
                R[j, i], R[i, j] = sign * s, -sign * s
                return R
    a = ca.DM(axis)
    return c * ca.SX.eye(3) + s * ca.skew(a) + (1 - c) * ca.mtimes(a, a.T)


@dataclass(frozen=True)
class Transform:
    """Pose (R, p) of a child frame in its parent frame."""

    R: ca.SX
    p: ca.SX

    def __matmul__(self, other: Transform) -> Transform:
        return Transform(ca.mtimes(self.R, other.R), ca.mtimes(self.R, other.p) + self.p)

    def matrix(self) -> ca.SX:
        T = ca.SX.eye(4)
        T[:3, :3] = self.R
        T[:3, 3] = self.p
        return T

    # twists (ω, v) and wrenches (m, f) between the two frames
    def twist_to_parent(self, w, v):
        """Ad_T V: child coordinates → parent coordinates."""
        w2 = ca.mtimes(self.R, w)
        return w2, ca.mtimes(self.R, v) + cross(self.p, w2)

    def twist_to_child(self, w, v):
        """Ad_{T⁻¹} V: parent coordinates → child coordinates."""
        return ca.mtimes(self.R.T, w), ca.mtimes(self.R.T, v - cross(self.p, w))

    def wrench_to_parent(self, m, f):
        """Ad_{T⁻¹}ᵀ F: a wrench acting on the child, in parent coordinates."""
        f2 = ca.mtimes(self.R, f)
        return ca.mtimes(self.R, m) + cross(self.p, f2), f2


def ad(w, v, w2, v2):
    """ad_V W = [V, W] = (ω × ω₂, ω × v₂ + v × ω₂)."""
    return cross(w, w2), cross(w, v2) + cross(v, w2)


def ad_star(w, v, m, f):
    """−ad_Vᵀ F = (ω × m + v × f, ω × f): the rate of change of a momentum F carried along V."""
    return cross(w, m) + cross(v, f), cross(w, f)


@dataclass(frozen=True)
class Inertia:
    """A rigid body's spatial inertia at a frame origin, in the 10 parameters it is linear in:
    mass ``m``, first moment ``h = m c`` (c: centre of mass), rotational inertia ``I`` about the
    frame origin. Then G = [[I, [h]], [[h]ᵀ, m 1]] and the sum of two bodies is the sum of their
    parameters, with no division — which keeps a symbolic payload cheap."""

    m: object
    h: object
    I: object

    @staticmethod
    def from_com(mass, com, inertia_com) -> Inertia:
        """The body of `mass` with centre `com` and rotational inertia `inertia_com` about it
        (the parallel-axis theorem); numbers, or CasADi SX if any argument is."""
        if any(isinstance(v, ca.SX) for v in (mass, com, inertia_com)):
            c = com
            shift = ca.dot(c, c) * ca.SX.eye(3) - ca.mtimes(c, c.T)
            return Inertia(mass, mass * c, inertia_com + mass * shift)
        c = np.asarray(com, dtype=float)
        Ic = np.asarray(inertia_com, dtype=float)
        return Inertia(float(mass), mass * c, Ic + mass * (c @ c * np.eye(3) - np.outer(c, c)))

    def about_com(self) -> np.ndarray:
        """The rotational inertia about the centre of mass (numbers; a body with mass)."""
        c = np.asarray(self.h) / float(self.m)
        return np.asarray(self.I) - Inertia.from_com(float(self.m), c, np.zeros((3, 3))).I

    @staticmethod
    def zero() -> Inertia:
        return Inertia(0.0, np.zeros(3), np.zeros((3, 3)))

    def __add__(self, other: Inertia) -> Inertia:
        return Inertia(self.m + other.m, self.h + other.h, self.I + other.I)

    def momentum(self, w, v):
        """G V = (I ω + h × v, m v − h × ω)."""
        h = ca.SX(self.h) if not isinstance(self.h, ca.SX) else self.h
        return ca.mtimes(ca.SX(self.I), w) + cross(h, v), self.m * v - cross(h, w)

    def matrix(self) -> ca.SX:
        G = ca.SX.zeros(6, 6)
        H = ca.skew(ca.SX(self.h))
        G[:3, :3] = ca.SX(self.I)
        G[:3, 3:] = H
        G[3:, :3] = H.T
        G[3:, 3:] = self.m * ca.SX.eye(3)
        return G

    def in_parent(self, T: Transform) -> Inertia:
        """The same body, with parameters at the parent frame's origin (child pose T):
        I' = R I Rᵀ − m [p]² − ([Rh][p] + [p][Rh]). I' is symmetric, and [p][Rh] = ([Rh][p])ᵀ:
        the upper triangle is formed and mirrored (the composite inertias of the CRBA: 55
        operations fewer on the default arm's symbolic bodies)."""
        R, p = ca.SX(T.R), ca.SX(T.p)
        Rh = ca.mtimes(R, ca.SX(self.h))
        P = ca.skew(p)
        RI = ca.mtimes(R, ca.SX(self.I))
        PP = ca.mtimes(P, P)
        X = ca.mtimes(ca.skew(Rh), P)
        I = ca.SX(3, 3)
        for i in range(3):
            for j in range(i, 3):
                I[i, j] = I[j, i] = (ca.dot(RI[i, :].T, R[j, :].T) - self.m * PP[i, j]
                                     - (X[i, j] + X[j, i]))
        return Inertia(self.m, Rh + self.m * p, I)


def numeric_in_parent(body: Inertia, T: np.ndarray) -> Inertia:
    """`Inertia.in_parent` on numbers (4x4 pose), for the loader."""
    R, p = T[:3, :3], T[:3, 3]
    Rh = R @ body.h
    P, RH = _skew(p), _skew(Rh)
    I = R @ body.I @ R.T - body.m * P @ P - RH @ P - P @ RH
    return Inertia(body.m, Rh + body.m * p, I)


def _skew(x: np.ndarray) -> np.ndarray:
    return np.array([[0, -x[2], x[1]], [x[2], 0, -x[0]], [-x[1], x[0], 0]])
