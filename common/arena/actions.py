"""The robot's action space: the paper's seven discrete actions.

| index | name         | v [m/s] | w [rad/s] |
|-------|--------------|---------|-----------|
| 0     | Forward      |  0.15   |  0        |
| 1     | Backwards    | -0.15   |  0        |
| 2     | Stop         |  0      |  0        |
| 3     | Left         |  0.15   | +0.75     |
| 4     | Right        |  0.15   | -0.75     |
| 5     | Strong Left  |  0.15   | +1.5      |
| 6     | Strong Right |  0.15   | -1.5      |

Positive w turns counter-clockwise (left), as in ROS. The world clamps every command to the
Turtlebot3 Burger's limits (`common/robot.py`).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np


class Action(NamedTuple):
    name: str
    v: float  # [m/s]
    w: float  # [rad/s], positive = counter-clockwise


ACTIONS: tuple[Action, ...] = (
    Action("Forward", 0.15, 0.0),
    Action("Backwards", -0.15, 0.0),
    Action("Stop", 0.0, 0.0),
    Action("Left", 0.15, 0.75),
    Action("Right", 0.15, -0.75),
    Action("Strong Left", 0.15, 1.5),
    Action("Strong Right", 0.15, -1.5),
)
NUM_ACTIONS = len(ACTIONS)
ACTION_V = np.array([a.v for a in ACTIONS], dtype=np.float64)
ACTION_W = np.array([a.w for a in ACTIONS], dtype=np.float64)


def action_velocities(actions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(v, w) arrays for an array of discrete action indices; raises on an index out of range."""
    actions = np.asarray(actions)
    if actions.dtype.kind not in "iu":
        if actions.dtype.kind == "f" and np.all(np.isfinite(actions)) and np.all(actions == np.round(actions)):
            actions = actions.astype(np.int64)
        else:
            raise ValueError(f"actions must be integers in 0..{NUM_ACTIONS - 1}, got {actions!r}")
    if actions.size and (actions.min() < 0 or actions.max() >= NUM_ACTIONS):
        raise ValueError(
            f"action out of range: allowed 0..{NUM_ACTIONS - 1} "
            f"({', '.join(f'{i}={a.name}' for i, a in enumerate(ACTIONS))}), got {actions.tolist()}"
        )
    return ACTION_V[actions], ACTION_W[actions]

