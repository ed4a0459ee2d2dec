"""DMLab's texture sets (shipped with labmaze) as downsampled in-memory assets.

labmaze ships 1024x1024 PNGs. MuJoCo decodes every texture of the model at each
recompile (every episode, since the maze changes) and uploads all of them to
the GPU when the rendering context is made, which dominated ``reset`` (about
1.6 s). At a 64x64 camera a wall face covers at most ~64 pixels, so the
textures are resized once per process (Lanczos, to ``resolution`` pixels a side,
cached) and handed to MJCF as ``mjcf.Asset`` bytes.
"""

from __future__ import annotations

import functools
import io

from dm_control import composer, mjcf
from labmaze import assets as labmaze_assets
from PIL import Image


@functools.cache
def downsampled_png(path: str, resolution: int) -> bytes:
    """PNG bytes of the RGB image at ``path`` resized to ``resolution`` squared."""
    with Image.open(path) as image:
        small = (
            image.convert("RGBA")
            .convert("RGB")
            .resize((resolution, resolution), Image.Resampling.LANCZOS)
        )
    buffer = io.BytesIO()
    small.save(buffer, format="PNG")
    return buffer.getvalue()


def _asset(path: str, resolution: int) -> mjcf.Asset:
    return mjcf.Asset(contents=downsampled_png(path, resolution), extension=".png")


class SkyBox(composer.Entity):
    """A labmaze skybox (``sky_01``..``sky_03``); exposes ``texture``."""

    def _build(self, style: str, resolution: int) -> None:
        paths = labmaze_assets.get_sky_texture_paths(style)
        self._mjcf_root = mjcf.RootElement(model="labmaze_" + style)
        self._texture = self._mjcf_root.asset.add(
            "texture",
            type="skybox",
            name="texture",
            fileleft=_asset(paths.left, resolution),
            fileright=_asset(paths.right, resolution),
            fileup=_asset(paths.up, resolution),
            filedown=_asset(paths.down, resolution),
            filefront=_asset(paths.front, resolution),
            fileback=_asset(paths.back, resolution),
        )

    @property
    def mjcf_model(self):
        return self._mjcf_root

    @property
    def texture(self):
        return self._texture


class _TextureSet(composer.Entity):
    """2-D textures of one labmaze style; exposes ``textures`` (a list)."""

    _paths_of = None  # labmaze_assets.get_{wall,floor}_texture_paths

    def _build(self, style: str, resolution: int) -> None:
        paths = type(self)._paths_of(style)
        self._mjcf_root = mjcf.RootElement(model="labmaze_" + style)
        self._textures = [
            self._mjcf_root.asset.add(
                "texture", type="2d", name=name, file=_asset(path, resolution)
            )
            for name, path in paths.items()
        ]

    @property
    def mjcf_model(self):
        return self._mjcf_root

    @property
    def textures(self):
        return self._textures


class WallTextures(_TextureSet):
    _paths_of = staticmethod(labmaze_assets.get_wall_texture_paths)


class FloorTextures(_TextureSet):
    _paths_of = staticmethod(labmaze_assets.get_floor_texture_paths)
