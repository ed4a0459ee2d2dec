"""Featurisation, shapes and loss of the chess state VQVAE."""

import chess
import jax
import jax.numpy as jnp
import numpy as np

from envs.chess import actions, observation
from networks import chess_state as cs
from networks.state_vqvae import (
    StateVQVAE,
    StateVQVAEConfig,
    reconstruction_loss,
    reconstruction_metrics,
)
from networks.vector_quantizer import VQ_RNG, VQ_STATE, VQConfig


def test_constants_match_envs():
    assert cs.OBSERVATION_SIZE == observation.OBSERVATION_SIZE == 72
    assert cs.NUM_ACTIONS == actions.NUM_ACTIONS == 4672
    assert cs.FIELD_LOGITS_SIZE == 123
    assert [s.name for s in cs.FIELD_SPECS] == list(observation.field_names())


def test_action_planes_from_and_to_square():
    board = chess.Board()
    a = actions.encode_move(board, chess.Move.from_uci("g1f3"))
    planes = np.asarray(cs.action_planes(jnp.array([a])))[0]
    assert planes.shape == (8, 8, 75)
    assert planes[..., :73].sum() == 1 and planes[0, 6, a % 73] == 1  # from g1
    assert planes[..., 73].sum() == 1 and planes[2, 5, 73] == 1  # to f3
    assert planes[0, 6, 74] == 1


def test_field_targets_clip_halfmove():
    obs = np.zeros((1, 72), np.int32)
    obs[0, 69] = 150
    obs[0, 68] = 3
    t = np.asarray(cs.field_targets(jnp.asarray(obs)))[0]
    assert t[5] == 100 and t[4] == 3


def _tiny(action_encoding="plane"):
    vq = VQConfig(num_codebooks=2, num_codes=4, code_dim=8)
    return StateVQVAE(
        StateVQVAEConfig(
            num_blocks=1,
            hidden=16,
            bottleneck=8,
            latent_channels=4,
            field_head_hidden=16,
            action_encoding=action_encoding,
            vq=vq,
        )
    )


def test_shapes_encode_decode_and_perfect_loss():
    obs = jnp.asarray(observation.encode_observation(chess.Board()))[None].repeat(3, 0)
    act = jnp.array([0, 100, 877])
    out = jax.eval_shape(
        lambda: _tiny("embedding").init_with_output(jax.random.PRNGKey(0), obs, act, obs)[0]
    )
    assert out.square_logits.shape == (3, 64, 13) and out.field_logits.shape == (3, 123)
    model = _tiny("plane")

    @jax.jit
    def run(key):
        v = model.init(key, obs, act, obs, train=True)
        out, upd = model.apply(v, obs, act, obs, train=True, mutable=[VQ_STATE], rngs={VQ_RNG: key})
        v2 = {"params": v["params"], **upd}
        idx = model.apply(v2, obs, act, obs, method=StateVQVAE.encode)
        sl, fl = model.apply(v2, obs, act, idx, method=StateVQVAE.decode)
        return out, idx, sl, fl

    out, idx, sl, fl = run(jax.random.PRNGKey(0))
    assert out.square_logits.shape == (3, 64, 13)
    assert out.field_logits.shape == (3, 123)
    assert out.vq.indices.shape == idx.shape == (3, 2)
    assert sl.shape == (3, 64, 13) and fl.shape == (3, 123)
    # Logits that put all mass on the targets give ~0 loss and exact matches.
    sq = jax.nn.one_hot(cs.square_targets(obs), 13) * 1e4
    fields = cs.field_features(obs) * 1e4
    assert float(reconstruction_loss(sq, fields, obs)) < 1e-3
    m = reconstruction_metrics(sq, fields, obs)
    assert float(m["exact_match"]) == 1.0
    decoded = cs.assemble_observation(sq, fields)
    np.testing.assert_array_equal(decoded, obs)
    # A wrong square breaks the exact match of that row only.
    sq2 = sq.at[0, 12].set(jax.nn.one_hot(5, 13) * 1e4)
    m2 = reconstruction_metrics(sq2, fields, obs)
    np.testing.assert_allclose(float(m2["exact_match"]), 2 / 3, rtol=1e-6)


def _mover_frame_squares(board: chess.Board, mover: chess.Color) -> np.ndarray:
    out = np.zeros(64, np.int32)
    for square, piece in board.piece_map().items():
        rel = square if mover == chess.WHITE else square ^ 56
        out[rel] = piece.piece_type + (0 if piece.color == mover else 6)
    return out


def test_afterstate_matches_python_chess():
    # Castling both ways, en passant, promotions (queen and under), for both colours.
    fens_moves = [
        ("r3k2r/pppppppp/8/8/8/8/PPPPPPPP/R3K2R w KQkq - 0 1", ["e1g1", "e1c1"]),
        ("r3k2r/pppppppp/8/8/8/8/PPPPPPPP/R3K2R b KQkq - 0 1", ["e8g8", "e8c8"]),
        ("4k3/8/8/3pP3/8/8/8/4K3 w - d6 0 1", ["e5d6", "e5e6"]),
        ("4k3/8/8/8/3Pp3/8/8/4K3 b - d3 0 1", ["e4d3"]),
        ("1n2k3/P7/8/8/8/8/7p/4K1N1 w - - 0 1", ["a7a8q", "a7b8n", "a7a8r"]),
        ("1n2k3/P7/8/8/8/8/7p/4K1N1 b - - 0 1", ["h2g1b", "h2h1q", "b8c6"]),
    ]
    sq, act, want = [], [], []
    for fen, moves in fens_moves:
        for uci in moves:
            board = chess.Board(fen)
            move = chess.Move.from_uci(uci)
            assert board.is_legal(move)
            mover = board.turn
            sq.append(observation.encode_observation(board)[:64])
            act.append(actions.encode_move(board, move))
            board.push(move)
            want.append(_mover_frame_squares(board, mover))
    got = cs.afterstate_squares(jnp.asarray(np.stack(sq)), jnp.asarray(act))
    np.testing.assert_array_equal(np.asarray(got), np.stack(want))
