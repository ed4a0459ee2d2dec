"""Choose MuJoCo's headless OpenGL backend before ``dm_control`` is imported.

``dm_control`` fixes its rendering backend when it is first imported, from the
``MUJOCO_GL`` environment variable. This module must therefore be imported
before anything that imports ``dm_control`` (``envs.maze`` does so first).

Policy:
  * ``MUJOCO_GL`` already set (by the user): respected as is.
  * otherwise EGL (GPU or Mesa's software EGL, no display needed) is probed in a
    short subprocess; if it cannot create a context, OSMesa (pure software) is
    used. The probe runs in a subprocess because PyOpenGL binds its platform at
    first import, so a failed in-process probe could not fall back any more.
    The choice is written to ``os.environ`` so worker processes inherit it and
    skip the probe (about 0.5 s once per process tree).
"""

from __future__ import annotations

import os
import subprocess
import sys

_PROBE = "from mujoco.egl import GLContext; c = GLContext(8, 8); c.make_current(); c.free()"


def _egl_works() -> bool:
    env = dict(os.environ, MUJOCO_GL="egl", PYOPENGL_PLATFORM="egl")
    try:
        result = subprocess.run(
            [sys.executable, "-c", _PROBE], env=env, capture_output=True, timeout=60
        )
    except (OSError, subprocess.TimeoutExpired):
        return False
    return result.returncode == 0


def ensure_headless_backend() -> str:
    """Sets ``MUJOCO_GL`` (and ``PYOPENGL_PLATFORM``) if unset; returns the backend."""
    backend = os.environ.get("MUJOCO_GL")
    if backend:
        return backend
    backend = "egl" if _egl_works() else "osmesa"
    os.environ["MUJOCO_GL"] = backend
    os.environ.setdefault("PYOPENGL_PLATFORM", backend)
    return backend


BACKEND = ensure_headless_backend()
