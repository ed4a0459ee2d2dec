"""Agents by name: ``NAME[:ARG][,key=value...]``.

Examples: ``random``, ``random,seed=7``, ``stockfish:0``,
``stockfish:5,movetime=0.1``, ``stockfish:20,nodes=20000,threads=2,hash=64``.
Later stages register their learned agents with ``register``.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

from actors.agents.base import Agent
from actors.agents.random_agent import RandomAgent
from actors.agents.stockfish_agent import StockfishAgent
from envs.chess.stockfish import StockfishConfig


@dataclasses.dataclass(frozen=True)
class AgentSpec:
    """A parsed agent spec string."""

    name: str
    arg: str | None
    options: dict[str, str]
    text: str


def parse_agent_spec(text: str) -> AgentSpec:
    """Parses ``NAME[:ARG][,key=value...]``; raises ValueError naming the spec."""
    if not text or not text.strip():
        raise ValueError("empty agent spec")
    head, *pairs = [part.strip() for part in text.strip().split(",")]
    name, _, arg = head.partition(":")
    options = {}
    for pair in pairs:
        key, eq, value = pair.partition("=")
        if not eq or not key:
            raise ValueError(f"agent spec {text!r}: option {pair!r} is not key=value")
        options[key.strip()] = value.strip()
    return AgentSpec(name.strip().lower(), arg.strip() or None, options, text)


def _pop(spec: AgentSpec, options: dict, key: str, cast, default=None):
    if key not in options:
        return default
    raw = options.pop(key)
    try:
        return cast(raw)
    except ValueError:
        raise ValueError(
            f"agent spec {spec.text!r}: option {key}={raw!r} is not a valid {cast.__name__}"
        ) from None


def _random(spec: AgentSpec, options: dict) -> Agent:
    return RandomAgent(seed=_pop(spec, options, "seed", int))


def _stockfish(spec: AgentSpec, options: dict) -> Agent:
    try:
        level = int(spec.arg) if spec.arg is not None else 20
    except ValueError:
        raise ValueError(
            f"agent spec {spec.text!r}: skill level {spec.arg!r} is not an integer 0..20"
        ) from None
    nodes = _pop(spec, options, "nodes", int)
    depth = _pop(spec, options, "depth", int)
    default_time = None if (nodes or depth) else 0.05
    config = StockfishConfig(
        path=options.pop("path", None),
        skill_level=level,
        move_time_s=_pop(spec, options, "movetime", float, default_time),
        nodes=nodes,
        depth=depth,
        threads=_pop(spec, options, "threads", int, 1),
        hash_mb=_pop(spec, options, "hash", int, 16),
    )
    return StockfishAgent(config)


_FACTORIES: dict[str, tuple[Callable[[AgentSpec, dict], Agent], str]] = {
    "random": (_random, "uniform over legal moves; options: seed"),
    "stockfish": (
        _stockfish,
        "stockfish:LEVEL (0..20); options: movetime (s), nodes, depth, threads, hash (MiB), path",
    ),
}


def register(name: str, factory: Callable[[AgentSpec, dict], Agent], help_text: str) -> None:
    """Adds an agent factory ``factory(spec, options) -> Agent`` under ``name``.

    The factory pops the options it understands; leftovers are reported as errors.
    """
    _FACTORIES[name] = (factory, help_text)


def available_agents() -> dict[str, str]:
    """Agent names and their one-line help."""
    return {name: help_text for name, (_, help_text) in sorted(_FACTORIES.items())}


def make_agent(text: str) -> Agent:
    """Builds the agent a spec string names."""
    spec = parse_agent_spec(text)
    if spec.name not in _FACTORIES:
        raise ValueError(
            f"unknown agent {spec.name!r} in spec {text!r}; available: "
            f"{', '.join(sorted(_FACTORIES))}"
        )
    options = dict(spec.options)
    agent = _FACTORIES[spec.name][0](spec, options)
    if options:
        agent.close()
        raise ValueError(f"agent spec {text!r}: unknown option(s) {', '.join(sorted(options))}")
    agent.name = spec.text
    return agent
