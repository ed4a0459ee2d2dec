"""Launchers: run a ``pipeline.program.Program`` as local processes or Ray actors."""

LAUNCHERS = ("local", "ray")


def make_launcher(program, launcher: str = "local", **kwargs):
    """The named launcher for ``program``, not started (``.run()`` runs it)."""
    if launcher == "local":
        from pipeline.launchers.local import LocalLauncher

        return LocalLauncher(program, **kwargs)
    if launcher == "ray":
        from pipeline.launchers.ray_launcher import RayLauncher

        return RayLauncher(program, **kwargs)
    raise ValueError(f"unknown launcher {launcher!r}; expected one of {LAUNCHERS}")


def launch(program, launcher: str = "local", **kwargs) -> dict:
    """Runs ``program`` to completion with the named launcher; returns per-node status."""
    return make_launcher(program, launcher, **kwargs).run()
