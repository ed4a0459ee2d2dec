"""The discrete action set and its mapping to the rolling-ball walker's controls.

The walker has two actuators, both with control range [-1, 1]:
  roll:  torque on the ball; -1 rolls it forwards (actuator gear is negative).
  steer: torque about the vertical axis; -1 turns left (counter-clockwise seen
         from above), +1 turns right.
An action is held for ``MazeConfig.control_timestep`` seconds (the action repeat).
"""

from __future__ import annotations

import enum

import numpy as np


class Action(enum.IntEnum):
    """Discrete actions; the integer is the index given to ``MazeEnv.step``."""

    NOOP = 0
    FORWARD = 1
    TURN_LEFT = 2
    TURN_RIGHT = 3
    FORWARD_LEFT = 4
    FORWARD_RIGHT = 5


NUM_ACTIONS = len(Action)

# (roll, steer) per action, indexed by Action.
_FORWARD = -1.0
_LEFT = -1.0
_RIGHT = 1.0
CONTROLS = np.array(
    [
        [0.0, 0.0],  # NOOP
        [_FORWARD, 0.0],  # FORWARD
        [0.0, _LEFT],  # TURN_LEFT
        [0.0, _RIGHT],  # TURN_RIGHT
        [_FORWARD, _LEFT],  # FORWARD_LEFT
        [_FORWARD, _RIGHT],  # FORWARD_RIGHT
    ],
    dtype=np.float64,
)
CONTROLS.setflags(write=False)
ACTUATOR_NAMES = ("roll", "steer")


def validate_action(action) -> int:
    """Returns ``action`` as an int, or raises ``ValueError`` naming the input."""
    array = np.asarray(action)
    if array.shape != () or not np.issubdtype(array.dtype, np.integer):
        raise ValueError(
            f"action must be a scalar integer in [0, {NUM_ACTIONS - 1}], got {action!r}"
        )
    index = int(array)
    if not 0 <= index < NUM_ACTIONS:
        raise ValueError(f"action {index} out of range [0, {NUM_ACTIONS - 1}] ({list(Action)})")
    return index


def controls_for(action) -> np.ndarray:
    """float64 [2] (roll, steer) controls of a discrete action."""
    return CONTROLS[validate_action(action)]
