"""First-person 3-D maze, the closest maintained stand-in for DeepMind Lab's
``explore_goal_locations_small`` family (VQM's second experiment).

Built from dm_control locomotion parts (rolling-ball walker, maze arena, goal +
apples task) and DMLab's own maze generator, labmaze. See ``environment.py`` for
observations, actions, rewards and seeding; ``config.py`` for every knob.

Importing this package picks a headless OpenGL backend first (``gl_backend``).
"""

from envs.maze import gl_backend  # noqa: I001  (must precede dm_control imports)
from envs.maze.actions import Action, NUM_ACTIONS
from envs.maze.config import MazeConfig
from envs.maze.environment import MazeEnv

__all__ = ["Action", "MazeConfig", "MazeEnv", "NUM_ACTIONS", "gl_backend"]
