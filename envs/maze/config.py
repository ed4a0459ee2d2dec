"""``MazeConfig``: every knob of the maze environment, validated at construction.

Units: metres for lengths, seconds for times, degrees for the camera's field of
view. Defaults reproduce the shape of DeepMind Lab's
``explore_goal_locations_small`` family (11x11 maze including the outer walls, up
to 4 rooms of 3..5 cells, goal +10 with teleport, apples +1) with a 64x64 RGB
first-person camera and 128-step episodes.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from typing import Any

from labmaze import assets as labmaze_assets


@dataclasses.dataclass(frozen=True)
class MazeConfig:
    """Specification of one maze environment.

    Maze layout (DMLab's generator, ``labmaze.RandomMaze``):
      maze_size: cells per side including the outer walls; odd, >= 5.
      max_rooms, room_min_size, room_max_size: rooms carved by the generator
        (odd sizes; DMLab's level: 4 rooms of 3..5 cells).
      cell_size: side of one maze cell in metres (``xy_scale`` of dm_control).
      wall_height: wall height in metres.
      texture_style: labmaze texture set ``style_01``..``style_05``; one wall and
        floor texture of it is drawn per episode from the seed.
      sky_style: labmaze skybox ``sky_01``..``sky_03``.
      texture_resolution: pixels per side the 1024-pixel labmaze textures are
        resized to (see ``envs.maze.textures``; 128 keeps 64x64 frames sharp).

    Objects (placed on distinct random free cells each episode):
      num_apples: apples worth ``apple_reward`` once each per episode.
      goal_reward: reward of touching the goal; the agent is then teleported
        to a random free cell (the goal stays where it is).
      goal_radius, apple_radius: sphere radii in metres; spheres rest on the floor
        and are collected when the walker overlaps them.

    Agent (dm_control's ``RollingBallWithHead``):
      camera_height: height in metres of the camera above the walker's head body,
        which rides 0.6 m above the floor (default eye height 0.9 m).
      camera_setback: metres the camera sits behind the ball's centre, so a wall
        the ball touches is at least ``0.2 + camera_setback`` m from the lens
        (DMLab's agent keeps about 0.3 m of a 2 m cell from walls).
      camera_fovy_deg: vertical field of view (square image, so also horizontal).
      roll_damping, steer_damping: joint damping; with the actuators' gears they
        set top speed (about 50/roll_damping * 0.2 m/s) and turn rate (about
        30/steer_damping rad/s).
      image_size: side of the square RGB observation in pixels.

    Time:
      control_timestep: seconds per agent step (the action repeat).
      physics_timestep: seconds per MuJoCo step; must divide control_timestep.
      episode_steps: agent steps per episode; the last one is a truncation
        (``StepType.LAST`` with discount 1).

    Implementation:
      vectorised_targets: use the numpy contact check of
        ``envs.maze.targets`` instead of dm_control's Python loop (same results,
        about 3x faster steps).
    """

    maze_size: int = 11
    max_rooms: int = 4
    room_min_size: int = 3
    room_max_size: int = 5
    cell_size: float = 2.0
    wall_height: float = 2.0
    texture_style: str = "style_01"
    sky_style: str = "sky_03"
    texture_resolution: int = 128
    num_apples: int = 8
    goal_reward: float = 10.0
    apple_reward: float = 1.0
    goal_radius: float = 0.5
    apple_radius: float = 0.3
    camera_height: float = 0.3
    camera_setback: float = 0.25
    camera_fovy_deg: float = 90.0
    roll_damping: float = 5.0
    steer_damping: float = 10.0
    image_size: int = 64
    control_timestep: float = 0.25
    physics_timestep: float = 0.005
    episode_steps: int = 128
    vectorised_targets: bool = True

    def __post_init__(self) -> None:
        _require(self.maze_size >= 5 and self.maze_size % 2 == 1, "maze_size", "an odd int >= 5")
        _require(self.max_rooms >= 0, "max_rooms", ">= 0")
        _require(
            3 <= self.room_min_size <= self.room_max_size < self.maze_size,
            "room_min_size/room_max_size",
            "3 <= room_min_size <= room_max_size < maze_size",
        )
        for name in ("cell_size", "wall_height", "goal_radius", "apple_radius"):
            _require(getattr(self, name) > 0, name, "> 0")
        _require(
            self.texture_style in labmaze_assets.MAZE_STYLES,
            "texture_style",
            f"one of {labmaze_assets.MAZE_STYLES}",
        )
        _require(
            self.sky_style in labmaze_assets.SKY_STYLES,
            "sky_style",
            f"one of {labmaze_assets.SKY_STYLES}",
        )
        _require(16 <= self.texture_resolution <= 1024, "texture_resolution", "in [16, 1024]")
        _require(self.num_apples >= 0, "num_apples", ">= 0")
        _require(self.image_size >= 8, "image_size", ">= 8")
        _require(
            0 <= self.camera_setback < self.cell_size / 2, "camera_setback", "in [0, cell_size/2)"
        )
        _require(0 < self.camera_fovy_deg < 180, "camera_fovy_deg", "in (0, 180)")
        _require(self.roll_damping > 0 and self.steer_damping > 0, "roll/steer_damping", "> 0")
        _require(self.episode_steps >= 1, "episode_steps", ">= 1")
        _require(self.physics_timestep > 0, "physics_timestep", "> 0")
        substeps = self.control_timestep / self.physics_timestep
        _require(
            substeps >= 1 and abs(substeps - round(substeps)) < 1e-6,
            "control_timestep",
            f"a positive multiple of physics_timestep={self.physics_timestep}",
        )

    @property
    def physics_substeps(self) -> int:
        """MuJoCo steps per agent step."""
        return round(self.control_timestep / self.physics_timestep)

    @classmethod
    def from_dict(cls, values: Mapping[str, Any]) -> MazeConfig:
        """Builds a config from a mapping, rejecting unknown keys by name."""
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(values) - known)
        if unknown:
            raise ValueError(
                f"unknown MazeConfig field(s) {unknown}; known fields: {sorted(known)}"
            )
        return cls(**values)

    def replace(self, **changes: Any) -> MazeConfig:
        """A copy with ``changes`` applied (unknown names raise ``ValueError``)."""
        return MazeConfig.from_dict({**dataclasses.asdict(self), **changes})


def _require(condition: bool, field: str, expectation: str) -> None:
    if not condition:
        raise ValueError(f"MazeConfig.{field} must be {expectation}")
