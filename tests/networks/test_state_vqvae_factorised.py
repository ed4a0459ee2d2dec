"""Factorised state VQVAE (agent + env latent sets) and trajectory code labelling."""

import chess
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from envs.chess import actions, observation
from networks.state_vqvae import StateVQVAE, StateVQVAEConfig, label_trajectory_codes
from networks.vector_quantizer import VQ_RNG, VQ_STATE, VQConfig

M_E, M_A = 2, 3


def _config(factorised: bool) -> StateVQVAEConfig:
    return StateVQVAEConfig(
        num_blocks=1,
        hidden=16,
        bottleneck=8,
        latent_channels=4,
        field_head_hidden=16,
        afterstate=True,
        vq=VQConfig(num_codebooks=M_E, num_codes=4, code_dim=8),
        agent_vq=VQConfig(num_codebooks=M_A, num_codes=5, code_dim=8) if factorised else None,
        agent_num_blocks=1,
    )


def _batch():
    board = chess.Board()
    moves = list(board.legal_moves)[:4]
    obs = np.stack([observation.encode_observation(board)] * 4)
    act = np.array([actions.encode_move(board, m) for m in moves], np.int32)
    nxt = []
    for m in moves:
        b = board.copy()
        b.push(m)
        b.push(next(iter(b.legal_moves)))
        nxt.append(observation.encode_observation(b))
    return jnp.asarray(obs), jnp.asarray(act), jnp.asarray(np.stack(nxt))


def test_config_properties():
    plain, fact = _config(False), _config(True)
    assert not plain.factorised and plain.num_agent_codebooks == 0
    assert plain.num_codebooks_total == M_E
    assert fact.factorised and (fact.num_env_codebooks, fact.num_agent_codebooks) == (M_E, M_A)
    assert fact.num_codebooks_total == M_E + M_A


def test_non_factorised_variables_unchanged():
    obs, act, nxt = _batch()
    v = jax.eval_shape(
        lambda: StateVQVAE(_config(False)).init(jax.random.PRNGKey(0), obs, act, nxt)
    )
    assert set(v["params"]) == {"encoder", "decoder"}
    assert set(v[VQ_STATE]) == {"quantizer"}
    f = jax.eval_shape(lambda: StateVQVAE(_config(True)).init(jax.random.PRNGKey(0), obs, act, nxt))
    assert set(f["params"]) == {"encoder", "decoder", "agent_encoder", "action_decoder"}
    assert set(f[VQ_STATE]) == {"quantizer", "agent_quantizer"}
    assert f[VQ_STATE]["agent_quantizer"]["codebooks"].codebook.shape == (M_A, 5, 8)

    # The factorised decoder's input has no action planes (75) and no after-state planes.
    def in_channels(variables):
        return variables["params"]["decoder"]["input_proj"]["kernel"].shape[2]

    assert in_channels(v) - in_channels(f) > 75


def test_factorised_encode_decode():
    obs, act, nxt = _batch()
    model = StateVQVAE(_config(True))

    @jax.jit
    def run(key):
        v = model.init(key, obs, act, nxt, train=True)
        out, upd = model.apply(v, obs, act, nxt, train=True, mutable=[VQ_STATE], rngs={VQ_RNG: key})
        v2 = {"params": v["params"], **upd}
        fwd = model.apply(v2, obs, act, nxt)
        idx = model.apply(v2, obs, act, nxt, method=StateVQVAE.encode)
        dec = model.apply(v2, obs, act, idx, method=StateVQVAE.decode)
        # The decoder never sees the action: any action gives the same logits.
        other = model.apply(v2, obs, jnp.zeros_like(act), idx, method=StateVQVAE.decode)
        logits = model.apply(v2, obs, idx[:, M_E:], method=StateVQVAE.decode_action)
        return fwd, idx, dec, other, logits

    fwd, idx, dec, other, logits = run(jax.random.PRNGKey(0))
    assert idx.shape == (4, M_E + M_A) and idx.dtype == jnp.int32
    np.testing.assert_array_equal(idx[:, :M_E], fwd.vq.indices)  # env codes first
    np.testing.assert_array_equal(idx[:, M_E:], fwd.agent_vq.indices)
    np.testing.assert_allclose(dec[0], fwd.square_logits, rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(dec[1], fwd.field_logits, rtol=1e-5, atol=1e-5)
    np.testing.assert_array_equal(dec[0], other[0])
    np.testing.assert_array_equal(dec[1], other[1])
    assert logits.shape == fwd.action_logits.shape == (4, 4672)
    np.testing.assert_allclose(logits, fwd.action_logits, rtol=1e-5, atol=1e-5)


def test_decode_action_needs_factorised():
    obs, act, nxt = _batch()
    model = StateVQVAE(_config(False))
    v = model.init(jax.random.PRNGKey(0), obs, act, nxt)
    with pytest.raises(ValueError):
        model.apply(v, obs, jnp.zeros((4, 1), jnp.int32), method=StateVQVAE.decode_action)


def _fake_encode(m_e, m_a):
    """Codes of transition t: env column j = 10 * t + j, agent column j = 100 + 10 * t + j.

    t is read off obs[:, 0] (the test puts the step index there) and checked
    against next_obs[:, 0] == t + 1 and action == 50 + t.
    """

    def encode(obs, action, next_obs):
        t = obs[:, 0]
        real = action > 0  # zero rows: padding of a fixed-size chunk
        np.testing.assert_array_equal(next_obs[real, 0], t[real] + 1)
        np.testing.assert_array_equal(action[real], 50 + t[real])
        env = 10 * t[:, None] + np.arange(m_e)[None]
        agent = 100 + 10 * t[:, None] + np.arange(m_a)[None]
        return np.concatenate([env, agent], 1) if m_a else env

    return encode


def _trajectory(t):
    obs = np.zeros((t, 72), np.int32)
    obs[:, 0] = np.arange(t)
    final = np.zeros(72, np.int32)
    final[0] = t
    return obs, 50 + np.arange(t), final


def test_label_trajectory_codes_non_factorised():
    obs, act, final = _trajectory(3)
    got = label_trajectory_codes(_fake_encode(2, 0), obs, act, final)
    np.testing.assert_array_equal(got, [[0, 1], [10, 11], [20, 21]])
    assert got.dtype == np.int32


@pytest.mark.parametrize("batch_size", [None, 2, 8])
def test_label_trajectory_codes_factorised_shift(batch_size):
    obs, act, final = _trajectory(3)
    got = label_trajectory_codes(
        _fake_encode(2, 2), obs, act, final, num_agent_codebooks=2, batch_size=batch_size
    )
    # codes[t] = (k^e_t, k^a_{t+1}), k^a_T = 0.
    want = [
        [0, 1, 110, 111],
        [10, 11, 120, 121],
        [20, 21, 0, 0],
    ]
    np.testing.assert_array_equal(got, want)
    assert got.dtype == np.int32
