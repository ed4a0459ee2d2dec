"""The task: DMLab-style goal (+10, then teleport) and apples (+1) in a random maze.

Built on dm_control's ``RepeatSingleGoalMazeAugmentedWithTargets`` (goal reward,
apple rewards, respawn after the goal), changed in three ways:
  * object placement is seeded and collision-free: each episode the goal and the
    apples take distinct free cells drawn with the task's ``random_state`` and
    the walker (re)spawns on one of the remaining free cells, so it never lands on
    an object (the stock task puts apples on labmaze's room objects only, can
    put the goal on an apple, and leaves surplus apples at the origin);
  * the episode never ends on reaching the goal or collecting every apple: the
    goal repeats (teleport) and only the step limit of ``MazeEnv`` ends it;
  * goal and apples may be ``VectorisedTargetSphere`` (fast) or dm_control's
    ``TargetSphere`` (stock), chosen by the caller.
Respawns zero the walker's velocity. Contact termination is off (the rolling ball has no body part that must not
touch the ground).
"""

from __future__ import annotations

import sys

import numpy as np
from dm_control import mjcf
from dm_control.locomotion.tasks import random_goal_maze

from envs.maze.arena import SeededMazeArena
from envs.maze.config import MazeConfig

GOAL_COLORS = ((0.8, 0.1, 0.6), (1.0, 0.4, 0.9))  # magenta checker, like DMLab's goal
APPLE_COLORS = ((0.1, 0.6, 0.1), (0.3, 0.9, 0.2))  # green checker


class GoalAndApplesMaze(random_goal_maze.RepeatSingleGoalMazeAugmentedWithTargets):
    """Goal + apples task on a ``SeededMazeArena``."""

    def __init__(self, walker, arena: SeededMazeArena, config: MazeConfig, target_class) -> None:
        goal = target_class(
            radius=config.goal_radius,
            height_above_ground=config.goal_radius,
            rgb1=GOAL_COLORS[0],
            rgb2=GOAL_COLORS[1],
            name="goal",
        )
        super().__init__(
            walker=walker,
            main_target=goal,
            maze_arena=arena,
            num_subtargets=0,
            target_reward_scale=config.goal_reward,
            subtarget_reward_scale=config.apple_reward,
            randomize_spawn_position=True,
            randomize_spawn_rotation=True,
            contact_termination=False,
            physics_timestep=config.physics_timestep,
            control_timestep=config.control_timestep,
        )
        self._max_repeats = sys.maxsize  # teleport after every goal, never terminate on it
        for i in range(config.num_apples):
            apple = target_class(
                radius=config.apple_radius,
                height_above_ground=config.apple_radius,
                rgb1=APPLE_COLORS[0],
                rgb2=APPLE_COLORS[1],
                name=f"apple_{i}",
            )
            self._subtargets.append(apple)
            arena.attach(apple)
        self._subtarget_rewarded = [False] * len(self._subtargets)
        self._apple_positions = np.zeros((len(self._subtargets), 3))

        camera = walker.observables.egocentric_camera
        camera.height = camera.width = config.image_size
        for observable in (
            walker.observables.proprioception
            + walker.observables.kinematic_sensors
            + walker.observables.dynamic_sensors
        ):
            observable.enabled = False  # unused; MazeEnv reads what it needs from physics

    @property
    def name(self) -> str:
        return "goal_and_apples_maze"

    def initialize_episode_mjcf(self, random_state: np.random.RandomState) -> None:
        arena: SeededMazeArena = self._maze_arena
        arena.regenerate(random_state)
        cells = arena.free_cells
        needed = 2 + len(self._subtargets)  # goal, apples, at least one spawn cell
        if len(cells) < needed:
            raise ValueError(
                f"maze has {len(cells)} free cells, need {needed} for the goal, "
                f"{len(self._subtargets)} apples and a spawn cell; lower MazeConfig.num_apples"
            )
        order = random_state.permutation(len(cells))
        world = arena.grid_to_world_positions([cells[i] for i in order])
        self._target_position = world[0]
        mjcf.get_attachment_frame(self._target.mjcf_model).pos = world[0]
        for apple, position in zip(self._subtargets, world[1:], strict=False):
            mjcf.get_attachment_frame(apple.mjcf_model).pos = position
        self._apple_positions = np.array(world[1 : 1 + len(self._subtargets)]).reshape(-1, 3)
        arena.set_spawn_positions(world[1 + len(self._subtargets) :])
        self._subtarget_rewarded = [False] * len(self._subtargets)

    def _respawn(self, physics, random_state) -> None:
        super()._respawn(physics, random_state)
        # Teleport at rest: the stock respawn keeps the ball's velocity (in world
        # axes, so it would keep rolling in its old direction after the turn).
        physics.data.qvel[:] = 0.0

    def should_terminate_episode(self, physics) -> bool:
        # Only the base task's failure checks (walker aliveness); see module docstring.
        return bool(random_goal_maze.NullGoalMaze.should_terminate_episode(self, physics))

    @property
    def goal_position(self) -> np.ndarray:
        """float64 [3], world position (metres) of the goal's cell centre."""
        return np.asarray(self._target_position, dtype=np.float64)

    @property
    def apple_positions(self) -> np.ndarray:
        """float64 [num_apples, 3], world positions (metres) of the apples' cells."""
        return self._apple_positions.copy()

    @property
    def apples_remaining(self) -> np.ndarray:
        """bool [num_apples], True for apples not yet collected this episode."""
        return ~np.array(self._subtarget_rewarded, dtype=bool).reshape(-1)

    @property
    def goals_reached(self) -> int:
        """Times the goal was reached this episode."""
        return int(self._targets_obtained)
