"""Loading ml_collections config files by spec and applying ``key=value`` overrides.

``load_config("configs/mbre.py:cpu_small")`` calls that file's ``get_config("cpu_small")``
(``get_config()`` without ``:ARG``), the convention of ``ml_collections.config_flags``,
for CLIs that take a config spec as a plain argument.
"""

from __future__ import annotations

import importlib.util
import json
import os


def load_config(spec: str):
    """Loads ``FILE.py[:ARG]`` by calling its ``get_config(ARG)``."""
    path, _, arg = spec.partition(":")
    if not os.path.isfile(path):
        raise FileNotFoundError(f"config file {path!r} not found")
    if not path.endswith(".py"):
        raise ValueError(f"config file {path!r} must be a Python file with get_config()")
    module_spec = importlib.util.spec_from_file_location("_loaded_config", path)
    module = importlib.util.module_from_spec(module_spec)
    module_spec.loader.exec_module(module)
    return module.get_config(arg) if arg else module.get_config()


def apply_overrides(config, overrides: list[str]) -> None:
    """``key.sub=value`` strings (values parsed as JSON, else kept as strings);
    an unknown field raises ``ValueError`` naming it."""
    for item in overrides:
        key, sep, raw = item.partition("=")
        if not sep or not key:
            raise ValueError(f"--set {item!r}: expected key=value")
        try:
            value = json.loads(raw)
        except json.JSONDecodeError:
            value = raw
        try:
            set_field(config, key, value)
        except KeyError as e:
            raise ValueError(f"--set {item!r}: {e.args[0]}") from None


def set_field(config, key: str, value) -> None:
    """Sets the existing (possibly nested, ``a.b.c``) field ``key``; KeyError naming the
    first unknown part."""
    node = config
    *parents, leaf = key.split(".")
    for name in parents:
        if name not in node:
            raise KeyError(f"config has no field {name!r}")
        node = node[name]
    if leaf not in node:
        raise KeyError(f"config has no field {key!r}")
    node[leaf] = value
