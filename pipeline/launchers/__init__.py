"""Launchers: run a ``pipeline.program.Program`` as local processes or Ray actors."""

LAUNCHERS = ("local", "ray")


def launch(program, launcher: str = "local", **kwargs) -> dict:
    """Runs ``program`` to completion with the named launcher; returns per-node status."""
    if launcher == "local":
        from pipeline.launchers.local import LocalLauncher

        return LocalLauncher(program, **kwargs).run()
    if launcher == "ray":
        from pipeline.launchers.ray_launcher import RayLauncher

        return RayLauncher(program, **kwargs).run()
    raise ValueError(f"unknown launcher {launcher!r}; expected one of {LAUNCHERS}")
