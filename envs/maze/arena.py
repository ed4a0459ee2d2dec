"""The maze arena: DMLab's maze generator (labmaze) with seeded texturing.

dm_control's ``RandomMazeWithTargets`` seeds labmaze from the global numpy RNG
and ``MazeWithTargets.regenerate`` draws wall and floor textures from it too, so
two environments built with the same seed differ. ``SeededMazeArena`` takes the
labmaze seed explicitly and draws every texture from the ``random_state`` the
task passes to ``regenerate``. It builds walls with the parent's code and lays
floor tiles itself (main corridor texture plus one distinct texture per room).

Coordinates: grid cell (row, col) of the text maze maps to world
``x = (col - (width-1)/2) * cell_size``, ``y = -(row - (height-1)/2) * cell_size``
(metres, maze centred on the origin, z up).
"""

from __future__ import annotations

import string

import labmaze
import numpy as np
from dm_control.locomotion.arenas import covering, mazes

from envs.maze import textures
from envs.maze.config import MazeConfig

WALL_CHAR = "*"
_MAIN_FLOOR_VARIATION = "."


class SeededMazeArena(mazes.MazeWithTargets):
    """A ``MazeWithTargets`` whose layout and textures are functions of seeds."""

    def _build(self, config: MazeConfig, maze_seed: int, name: str = "maze") -> None:
        maze = labmaze.RandomMaze(
            height=config.maze_size,
            width=config.maze_size,
            max_rooms=config.max_rooms,
            room_min_size=config.room_min_size,
            room_max_size=config.room_max_size,
            spawns_per_room=0,
            objects_per_room=0,
            random_seed=int(maze_seed),
        )
        super()._build(
            maze=maze,
            xy_scale=config.cell_size,
            z_height=config.wall_height,
            skybox_texture=textures.SkyBox(config.sky_style, config.texture_resolution),
            wall_textures=textures.WallTextures(config.texture_style, config.texture_resolution),
            floor_textures=textures.FloorTextures(config.texture_style, config.texture_resolution),
            name=name,
        )
        self._free_cells: tuple[tuple[int, int], ...] = ()

    def regenerate(self, random_state: np.random.RandomState) -> None:
        """Draws the next maze layout (labmaze's own seeded RNG) and its textures
        (from ``random_state``), and rebuilds wall and floor geoms."""
        self._maze.regenerate()
        self._find_spawn_and_target_positions()
        layer = self._maze.entity_layer
        self._free_cells = tuple(
            (int(r), int(c)) for r, c in zip(*np.nonzero(layer != WALL_CHAR), strict=True)
        )
        for geom_name in self._texturing_geom_names:
            del self._mjcf_root.worldbody.geom[geom_name]
        self._texturing_geom_names = []
        for material_name in self._texturing_material_names:
            del self._mjcf_root.asset.material[material_name]
        self._texturing_material_names = []
        self._maze_body.geom.clear()

        self._current_wall_texture = {
            char: textures[random_state.randint(len(textures))]
            for char, textures in self._wall_textures.items()
        }
        for char in self._wall_textures:
            self._make_wall_geoms(char)
        self._make_seeded_floor(random_state)

    def _make_seeded_floor(self, random_state: np.random.RandomState) -> None:
        textures = list(self._floor_textures)
        main = textures.pop(random_state.randint(len(textures)))
        variations = self._maze.variations_layer
        for variation in _MAIN_FLOOR_VARIATION + string.ascii_uppercase:
            if variation not in variations:
                break
            if variation == _MAIN_FLOOR_VARIATION or not textures:
                texture = main
            else:
                texture = textures[random_state.randint(len(textures))]
            tiles = covering.make_walls(variations, wall_char=variation, make_odd_sized_walls=True)
            for i, tile in enumerate(tiles):
                self._add_floor_tile(f"floor_{variation}_{i}", tile, texture)

    def _add_floor_tile(self, tile_name: str, tile, texture) -> None:
        mid_row = (tile.start.y + tile.end.y - 1) / 2
        mid_col = (tile.start.x + tile.end.x - 1) / 2
        position = [
            (mid_col - self._x_offset) * self._xy_scale,
            -(mid_row - self._y_offset) * self._xy_scale,
            0.0,
        ]
        half_x = (tile.end.x - mid_col - 0.5) * self._xy_scale
        half_y = (tile.end.y - mid_row - 0.5) * self._xy_scale
        material = self._mjcf_root.asset.add(
            "material",
            name=tile_name,
            texture=texture,
            texrepeat=[2 * half_x / self._xy_scale, 2 * half_y / self._xy_scale],
        )
        self._mjcf_root.worldbody.add(
            "geom",
            name=tile_name,
            type="plane",
            material=material,
            pos=position,
            size=[half_x, half_y, self._xy_scale],
            contype=0,
            conaffinity=0,
        )
        self._texturing_material_names.append(tile_name)
        self._texturing_geom_names.append(tile_name)

    @property
    def free_cells(self) -> tuple[tuple[int, int], ...]:
        """Grid (row, col) of every non-wall cell of the current maze."""
        return self._free_cells

    def set_spawn_positions(self, world_positions) -> None:
        """Sets the world positions [k, 3] (metres) the walker may spawn at."""
        self._spawn_positions = tuple(np.asarray(p, dtype=np.float64) for p in world_positions)
