"""``MazeEnv``: the first-person goal-and-apples maze as a ``dm_env.Environment``.

Observations (dict):
  pixels:   uint8 [S, S, 3], RGB first-person camera, S = ``MazeConfig.image_size``.
  position: float64 [2], walker (x, y) in metres, maze centred on the origin.
            Privileged/debug information, not part of DMLab's observation.
  yaw:      float64 [], camera heading in radians in [-pi, pi], counter-clockwise
            from +x. Privileged/debug information.
Actions: int in [0, NUM_ACTIONS), see ``envs.maze.actions.Action``; each is held
for ``control_timestep`` seconds (``physics_substeps`` MuJoCo steps).
Rewards: float32, ``goal_reward`` (10) per goal touch plus ``apple_reward`` (1) per
new apple, so a step's reward is 10*g + a for small counts g, a (usually 0).
Discount: 1.0 always. The episode ends by truncation after ``episode_steps``
agent steps (``StepType.LAST`` with discount 1); the task never terminates.

Seeding: ``seed`` -> ``numpy.random.SeedSequence(seed)`` -> two 31-bit seeds: one
for labmaze's generator (layouts of successive episodes), one for the
``RandomState`` dm_control passes to the task (textures, goal/apple/spawn cells,
spawn heading). Same seed and actions give identical frames and rewards.
"""

from __future__ import annotations

import logging

import dm_env
import numpy as np
from absl import logging as absl_logging
from dm_control import composer
from dm_control.locomotion.props import target_sphere
from dm_control.locomotion.walkers import jumping_ball
from dm_env import specs

from envs.maze import actions
from envs.maze.arena import SeededMazeArena
from envs.maze.config import MazeConfig
from envs.maze.targets import VectorisedTargetSphere
from envs.maze.task import GoalAndApplesMaze

_CAMERA_OBSERVABLE = "walker/egocentric_camera"
_HIDDEN_GEOM_GROUP = 3


class _DropNoFreeJointWarning(logging.Filter):
    """dm_control's respawn asks the walker to rotate its velocity, which the
    ball (slide root joints, no free joint) cannot, and logs a warning at every
    reset and teleport; ``GoalAndApplesMaze`` zeroes the velocity there instead."""

    def filter(self, record: logging.LogRecord) -> bool:
        return "Cannot set velocity on Entity with no free joint" not in record.getMessage()


absl_logging.get_absl_logger().addFilter(_DropNoFreeJointWarning())


def derive_seeds(seed: int) -> tuple[int, int]:
    """(maze_seed, task_seed), both in [0, 2**31), from one user seed."""
    if isinstance(seed, bool) or not isinstance(seed, int | np.integer) or seed < 0:
        raise ValueError(f"seed must be a non-negative int, got {seed!r}")
    maze_seed, task_seed = np.random.SeedSequence(int(seed)).generate_state(2) >> 1
    return int(maze_seed), int(task_seed)


def build_walker(config: MazeConfig) -> jumping_ball.RollingBallWithHead:
    """dm_control's rolling ball with a head-mounted camera, damped for
    first-person-style control (little coasting after a key is released)."""
    walker = jumping_ball.RollingBallWithHead(camera_height=config.camera_height)
    root = walker.mjcf_model
    # The camera mount's +y is the walker's forward axis (the stock mount is 0.15 m
    # ahead of the centre, which leaves the lens 5 cm from a wall the ball touches).
    root.find("body", "egocentric_camera").pos[1] = -config.camera_setback
    root.find("joint", "roll").damping = config.roll_damping
    root.find("joint", "steer").damping = config.steer_damping
    walker.egocentric_camera.fovy = config.camera_fovy_deg
    # Hide the walker's own body from rendering (MuJoCo draws geom groups 0-2 by
    # default); collisions are unaffected. DMLab's first-person view shows no body.
    for geom in root.find_all("geom"):
        geom.group = _HIDDEN_GEOM_GROUP
    # The ball's 973x5838 cube texture is never seen from the walker's own camera
    # but is decoded and uploaded at every episode's recompile; use a tiny checker.
    body = root.find("texture", "body")
    body.file = body.gridsize = body.gridlayout = None
    body.builtin, body.rgb1, body.rgb2 = "checker", (0.3, 0.3, 0.3), (0.6, 0.6, 0.6)
    body.width = body.height = 32
    return walker


class MazeEnv(dm_env.Environment):
    """First-person 3-D maze with a goal and apples (see module docstring)."""

    def __init__(self, config: MazeConfig | None = None, seed: int = 0) -> None:
        self._config = config if config is not None else MazeConfig()
        if not isinstance(self._config, MazeConfig):
            raise TypeError(f"config must be a MazeConfig, got {type(self._config).__name__}")
        maze_seed, task_seed = derive_seeds(seed)
        self._walker = build_walker(self._config)
        self._arena = SeededMazeArena(config=self._config, maze_seed=maze_seed)
        target_class = (
            VectorisedTargetSphere
            if self._config.vectorised_targets
            else target_sphere.TargetSphere
        )
        self._task = GoalAndApplesMaze(self._walker, self._arena, self._config, target_class)
        self._env = composer.Environment(
            task=self._task,
            random_state=np.random.RandomState(task_seed),
            strip_singleton_obs_buffer_dim=True,
        )
        self._control = np.zeros(self._env.action_spec().shape, dtype=np.float64)
        self._control_index = self._resolve_actuators()
        self._steps = 0
        self._needs_reset = True

    def _resolve_actuators(self) -> np.ndarray:
        names = self._env.action_spec().name.split("\t")
        short = [name.split("/")[-1] for name in names]
        missing = [n for n in actions.ACTUATOR_NAMES if n not in short]
        if missing:
            raise RuntimeError(f"walker lacks actuators {missing}; it has {names}")
        return np.array([short.index(n) for n in actions.ACTUATOR_NAMES])

    @property
    def config(self) -> MazeConfig:
        return self._config

    @property
    def physics(self):
        """The dm_control physics (debug/tests; changing it changes the episode)."""
        return self._env.physics

    @property
    def task(self) -> GoalAndApplesMaze:
        return self._task

    @property
    def walker(self):
        return self._walker

    @property
    def maze_layout(self) -> str:
        """Text map of the current maze ('*' wall, ' ' floor), row 0 at +y."""
        return str(self._arena.maze.entity_layer)

    def reset(self) -> dm_env.TimeStep:
        timestep = self._env.reset()
        self._steps = 0
        self._needs_reset = False
        return dm_env.restart(self._observation(timestep))

    def step(self, action) -> dm_env.TimeStep:
        index = actions.validate_action(action)
        if self._needs_reset:
            return self.reset()
        self._control[self._control_index] = actions.CONTROLS[index]
        timestep = self._env.step(self._control)
        self._steps += 1
        observation = self._observation(timestep)
        reward = np.float32(timestep.reward)
        if self._steps >= self._config.episode_steps:
            self._needs_reset = True
            return dm_env.truncation(reward, observation, discount=np.float32(1.0))
        if timestep.last():  # not reached by this task; kept for safety
            self._needs_reset = True
            return dm_env.termination(reward, observation)
        return dm_env.transition(reward, observation, discount=np.float32(1.0))

    def _observation(self, timestep: dm_env.TimeStep) -> dict[str, np.ndarray]:
        physics = self._env.physics
        pixels = np.array(timestep.observation[_CAMERA_OBSERVABLE], dtype=np.uint8)
        position = np.array(physics.bind(self._walker.root_body).xpos[:2], dtype=np.float64)
        camera_axes = np.asarray(physics.bind(self._walker.egocentric_camera).xmat).reshape(3, 3)
        forward = -camera_axes[:, 2]  # cameras look along their local -z
        yaw = np.float64(np.arctan2(forward[1], forward[0]))
        return {"pixels": pixels, "position": position, "yaw": yaw}

    def observation_spec(self) -> dict[str, specs.Array]:
        size = self._config.image_size
        return {
            "pixels": specs.BoundedArray(
                (size, size, 3), np.uint8, minimum=0, maximum=255, name="pixels"
            ),
            "position": specs.Array((2,), np.float64, name="position"),
            "yaw": specs.BoundedArray((), np.float64, minimum=-np.pi, maximum=np.pi, name="yaw"),
        }

    def action_spec(self) -> specs.DiscreteArray:
        return specs.DiscreteArray(actions.NUM_ACTIONS, dtype=np.int64, name="action")

    def reward_spec(self) -> specs.Array:
        return specs.Array((), np.float32, name="reward")

    def discount_spec(self) -> specs.BoundedArray:
        return specs.BoundedArray((), np.float32, minimum=0.0, maximum=1.0, name="discount")

    def close(self) -> None:
        self._env.close()
