"""Agents by name: ``NAME[:ARG][,key=value...]``.

Examples: ``random``, ``random,seed=7``, ``stockfish:0``,
``stockfish:5,movetime=0.1``, ``stockfish:20,nodes=20000,threads=2,hash=64``,
``stockfish:0,elo=1350,nodes=20000`` (UCI_LimitStrength at UCI_Elo 1350),
``stockfish:0,nodes=256,random=0.5,seed=1`` (half its moves uniformly random).
Later stages register their learned agents with ``register``.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

from actors.agents.base import Agent
from actors.agents.noisy_agent import NoisyAgent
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
        uci_elo=_pop(spec, options, "elo", int),
    )
    noise = _pop(spec, options, "random", float, 0.0)
    seed = _pop(spec, options, "seed", int)
    if not 0.0 <= noise <= 1.0:
        raise ValueError(f"agent spec {spec.text!r}: random={noise} is not in [0, 1]")
    try:
        agent = StockfishAgent(config)
    except ValueError as e:
        raise ValueError(f"agent spec {spec.text!r}: {e}") from None
    return NoisyAgent(agent, noise, seed) if noise else agent


def _checkpoint(spec: AgentSpec, options: dict) -> str:
    path = options.pop("checkpoint", None) or spec.arg
    if not path:
        raise ValueError(
            f"agent spec {spec.text!r}: needs checkpoint=PATH (a transition "
            "learner workdir or one of its checkpoints/<step> folders)"
        )
    return path


def _learned(kind: str, expected_paths: tuple[str, ...] | None = None):
    def factory(spec: AgentSpec, options: dict) -> Agent:
        from actors.agents import learned  # lazy: JAX and the model

        bundle = learned.load_bundle(_checkpoint(spec, options))
        if expected_paths and bundle.path not in expected_paths:
            raise ValueError(
                f"agent spec {spec.text!r}: checkpoint is a {bundle.path!r} model, "
                f"expected one of {expected_paths}"
            )
        if kind != "imitation" and bundle.path == "trunk":
            raise ValueError(
                f"agent spec {spec.text!r}: checkpoint is a trunk (no dynamics to "
                "search or unroll with); use imitation"
            )
        if kind == "imitation":
            return learned.ImitationAgent(bundle, spec.text)
        if kind == "qvalue":
            return learned.QValueAgent(bundle, spec.text)
        return learned.MCTSAgent(
            bundle,
            spec.text,
            simulations=_pop(spec, options, "simulations", int, 100),
            chance_mode=options.pop("chance_mode", "neutral"),
            sample_moves=_pop(spec, options, "sample_moves", int, 0),
            seed=_pop(spec, options, "seed", int, 0),
            top_k=_pop(spec, options, "top_k", int, 16),
            root_slots=_pop(spec, options, "root_slots", int, 128),
            chance_top_k=_pop(spec, options, "chance_top_k", int, learned.DEFAULT_CHANCE_TOP_K),
            shrink_ratio=_pop(spec, options, "shrink_ratio", int, 4),
        )

    return factory


_MCTS_HELP = (
    "options: checkpoint=PATH, simulations, chance_mode (neutral|adversarial|"
    "cooperative), sample_moves (first N moves sampled from visits), seed, top_k, "
    "root_slots, chance_top_k (joint codes kept per chance node, default 32; 0 = all), "
    "shrink_ratio (a batch pads to a compiled size until it fills 1/N of it, default 4)"
)

_FACTORIES: dict[str, tuple[Callable[[AgentSpec, dict], Agent], str]] = {
    "imitation": (_learned("imitation"), "argmax of a transition model's policy; checkpoint=PATH"),
    "qvalue": (_learned("qvalue"), "best one-step value of a transition model; checkpoint=PATH"),
    "mcts": (_learned("mcts"), "MCTS with any transition model; " + _MCTS_HELP),
    "vq_hybrid": (_learned("mcts", ("vq_hybrid",)), "MCTS with a VQHybrid model; " + _MCTS_HELP),
    "vq_pure": (_learned("mcts", ("vq_pure",)), "MCTS with a VQPure model; " + _MCTS_HELP),
    "muzero": (
        _learned("mcts", ("muzero_two_player", "muzero_single_player")),
        "MCTS with a MuZeroChess model; " + _MCTS_HELP,
    ),
    "random": (_random, "uniform over legal moves; options: seed"),
    "stockfish": (
        _stockfish,
        "stockfish:LEVEL (0..20); options: movetime (s), nodes, depth, threads, hash (MiB), "
        "path, elo (UCI_LimitStrength at this UCI_Elo, 1350..2850, replaces the level), "
        "random (probability of a uniformly random legal move instead), seed",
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
