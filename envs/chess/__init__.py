"""Chess environments and encodings (observation layout, AlphaZero actions)."""

from envs.chess import actions, observation
from envs.chess.actions import NUM_ACTIONS, decode_move, encode_move, legal_mask
from envs.chess.observation import OBSERVATION_SIZE, decode_observation, encode_observation

__all__ = [
    "NUM_ACTIONS",
    "OBSERVATION_SIZE",
    "actions",
    "decode_move",
    "decode_observation",
    "encode_move",
    "encode_observation",
    "legal_mask",
    "observation",
]
