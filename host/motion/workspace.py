"""The arm's workspace: how far the tool can reach."""

from __future__ import annotations

import numpy as np
from tvude.codegen.model import Robot


def reach(robot: Robot) -> float:
    """Length of the chain from the second joint's origin to the tip, at full extension
    (the sum of the offsets between successive joint frames): the paper's "full extension"."""
    frames = robot.chain.home_frames()
    points = [T[:3, 3] for T in frames[min(1, robot.n - 1):]] + [robot.N[:3, 3]]
    return float(sum(np.linalg.norm(b - a) for a, b in zip(points, points[1:], strict=False)))
