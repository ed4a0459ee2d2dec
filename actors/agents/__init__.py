"""Chess agents behind one interface (``base.Agent``), built from a spec string."""

from actors.agents.base import Agent, SearchLimit
from actors.agents.registry import available_agents, make_agent, parse_agent_spec

__all__ = ["Agent", "SearchLimit", "available_agents", "make_agent", "parse_agent_spec"]
