"""Tests of the maze A2C learner, its collector and the episode-file contract.

Kept tiny: 16x16 frames, 6-step episodes, 2 envs, a handful of updates.
"""

from __future__ import annotations

import os

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from actors.maze_collection import collector_from_config
from configs import maze_a2c as maze_a2c_configs
from envs.maze import NUM_ACTIONS
from envs.maze import episode_files as ef
from learners.common.summary import read_jsonl
from learners.maze_a2c import learner as a2c
from networks.maze_agent import MazeAgentConfig, MazeAgentNet
from runstore.checkpoints import Checkpointer

IMAGE = 16
EPISODE_STEPS = 6


def test_n_step_returns_bootstrap_and_episode_ends():
    rewards = jnp.array([[1.0, 0.0], [2.0, 1.0], [3.0, 0.0]])  # [T=3, B=2]
    g = 0.5
    no_ends = jnp.full((3, 2), g)
    bootstrap = jnp.array([4.0, 8.0])
    returns = a2c.n_step_returns(rewards, no_ends, bootstrap)
    # env 0: G2 = 3 + .5*4 = 5, G1 = 2 + .5*5 = 4.5, G0 = 1 + .5*4.5 = 3.25
    # env 1: G2 = 0 + .5*8 = 4, G1 = 1 + .5*4 = 3, G0 = 0 + .5*3 = 1.5
    np.testing.assert_allclose(returns, [[3.25, 1.5], [4.5, 3.0], [5.0, 4.0]])
    # Without bootstrap (zero value after the unroll).
    np.testing.assert_allclose(
        a2c.n_step_returns(rewards, no_ends, jnp.zeros(2)), [[2.75, 0.5], [3.5, 1.0], [3.0, 0.0]]
    )
    # Episode of env 0 ends at t=1 (discount 0 there); env 1 ends at t=2.
    ends = no_ends.at[1, 0].set(0.0).at[2, 1].set(0.0)
    # env 0: G2 = 5, G1 = 2, G0 = 1 + .5*2 = 2; env 1: G2 = 0, G1 = 1, G0 = .5
    np.testing.assert_allclose(
        a2c.n_step_returns(rewards, ends, bootstrap), [[2.0, 0.5], [2.0, 1.0], [5.0, 0.0]]
    )


def test_a2c_loss_uses_discount_and_dones():
    """Loss parts against hand numbers with a constant network (logits 0, value v)."""
    v = 1.0

    def apply_fn(params, pixels):
        n = pixels.shape[0]
        return jnp.zeros((n, NUM_ACTIONS)), jnp.full((n,), v) + 0.0 * params

    batch = {
        "pixels": jnp.zeros((2, 1, 4, 4, 3), jnp.uint8),
        "actions": jnp.array([[0], [1]], jnp.int32),
        "rewards": jnp.array([[1.0], [2.0]]),
        "dones": jnp.array([[1.0], [0.0]]),
        "bootstrap_pixels": jnp.zeros((1, 4, 4, 3), jnp.uint8),
    }
    hyper = a2c.A2CHyper(discount=0.9, value_coef=0.5, entropy_coef=0.01)
    loss, m = a2c.a2c_loss(jnp.zeros(()), apply_fn, batch, hyper)
    returns = np.array([1.0, 2.0 + 0.9 * v])  # t=0 ends its episode, t=1 bootstraps
    adv = returns - v
    logp = -np.log(NUM_ACTIONS)
    np.testing.assert_allclose(m["pg_loss"], -np.mean(logp * adv), rtol=1e-6)
    np.testing.assert_allclose(m["value_loss"], np.mean(adv**2), rtol=1e-6)
    np.testing.assert_allclose(m["entropy"], np.log(NUM_ACTIONS), rtol=1e-6)
    expected = m["pg_loss"] + 0.5 * m["value_loss"] - 0.01 * m["entropy"]
    np.testing.assert_allclose(loss, expected, rtol=1e-6)


@pytest.mark.parametrize("reward, sign", [(5.0, 1.0), (-5.0, -1.0)])
def test_update_moves_taken_action_with_advantage(reward, sign):
    config = maze_a2c_configs.get_config("cpu_small")
    config.optim.learning_rate = 1e-4
    network = MazeAgentNet(MazeAgentConfig(num_actions=NUM_ACTIONS, mlp_hidden=32))
    apply_fn = a2c.make_apply_fn(network)
    optimizer = a2c.make_optimizer(config)
    state = a2c.init_state(network, optimizer, IMAGE, jax.random.PRNGKey(0))
    pixels = jax.random.randint(jax.random.PRNGKey(1), (1, 2, IMAGE, IMAGE, 3), 0, 255)
    batch = {
        "pixels": pixels.astype(jnp.uint8),
        "actions": jnp.array([[2, 2]], jnp.int32),
        "rewards": jnp.full((1, 2), reward),
        "dones": jnp.ones((1, 2)),
        "bootstrap_pixels": pixels[0].astype(jnp.uint8),
    }
    hyper = a2c.A2CHyper(discount=0.99, value_coef=0.0, entropy_coef=0.0)
    update = a2c.make_update_fn(apply_fn, optimizer, hyper)

    def log_prob_taken(params):
        logits, _ = apply_fn(params, batch["pixels"][0])
        return np.asarray(jax.nn.log_softmax(logits)[:, 2])

    before = log_prob_taken(state.params)
    new_state, metrics = update(state, batch)
    after = log_prob_taken(new_state.params)
    assert int(new_state.step) == 1
    assert np.sign(float(metrics["mean_advantage"])) == sign
    assert np.all(sign * (after - before) > 0), (before, after)


def _tiny_config():
    config = maze_a2c_configs.get_config("cpu_small")
    config.env.image_size = IMAGE
    config.env.episode_steps = EPISODE_STEPS
    config.env_base_seed = 100
    config.num_envs = 2
    config.unroll_length = 4
    config.model.mlp_hidden = 32
    config.checkpoint_every = 2
    config.log_every = 1
    config.tensorboard = False
    return config


def _episodes(directory):
    paths = sorted(os.path.join(directory, n) for n in os.listdir(directory))
    return [ef.load_episode(p) for p in paths]


def test_tiny_run_writes_episodes_and_resumes(tmp_path):
    config = _tiny_config()
    workdir, episodes_dir = str(tmp_path / "work"), str(tmp_path / "episodes")

    def make_collector(apply_fn):
        return collector_from_config(config, episodes_dir, apply_fn)

    # 3 updates x 4 steps = 12 steps per env = 2 episodes of 6 per env.
    state = a2c.train(config, make_collector, workdir, num_updates=3, log_fn=None)
    assert int(state.step) == 3
    first = _episodes(episodes_dir)
    assert sorted(os.listdir(episodes_dir)) == [
        ef.episode_filename(seed, i) for seed in (100, 101) for i in (0, 1)
    ]
    for ep in first:
        T = EPISODE_STEPS
        assert ep["frames"].dtype == np.uint8 and ep["frames"].shape == (T + 1, IMAGE, IMAGE, 3)
        assert ep["actions"].dtype == np.int64 and ep["actions"].shape == (T,)
        assert ep["rewards"].dtype == np.float32 and ep["rewards"].shape == (T,)
        assert ep["positions"].dtype == np.float64 and ep["positions"].shape == (T + 1, 2)
        for k in ("seed", "episode_index", "learner_step"):
            assert ep[k].dtype == np.int64 and np.ndim(ep[k]) == 0
        assert ep["policy"] == "a2c"
        assert np.all((ep["actions"] >= 0) & (ep["actions"] < NUM_ACTIONS))
    # Episode 0 starts at update 0; episode 1 starts at step 6 = update 1 (steps 4..7).
    assert [int(e["learner_step"]) for e in first if e["seed"] == 100] == [0, 1]
    metrics = read_jsonl(os.path.join(workdir, "metrics.jsonl"))
    assert [r["step"] for r in metrics] == [1, 2, 3]
    assert {"train/pg_loss", "train/value_loss", "train/entropy"} <= set(metrics[0])
    assert metrics[1]["train/episodes"] == 2.0  # both envs finish an episode at step 6
    assert metrics[1]["train/env_steps_per_sec"] > 0

    saved = Checkpointer(os.path.join(workdir, "checkpoints"), 2).restore(state)
    for a, b in zip(jax.tree.leaves(saved), jax.tree.leaves(state), strict=True):
        np.testing.assert_array_equal(a, b)  # step, params and optimiser state

    # Resume: continues from update 3 to 6; each env plays 12 more steps = 2 episodes.
    state = a2c.train(config, make_collector, workdir, num_updates=6, log_fn=None)
    assert int(state.step) == 6
    metrics = read_jsonl(os.path.join(workdir, "metrics.jsonl"))
    assert [r["step"] for r in metrics][3:] == [4, 5, 6]
    episodes = _episodes(episodes_dir)
    assert len(episodes) == 8
    for seed in (100, 101):
        mine = [e for e in episodes if e["seed"] == seed]
        assert [int(e["episode_index"]) for e in mine] == [0, 1, 2, 3]
        steps = [int(e["learner_step"]) for e in mine]
        assert steps == sorted(steps) and steps[2] >= 3
    # The first run's files were not rewritten.
    for old in first:
        path = os.path.join(episodes_dir, ef.episode_filename(old["seed"], old["episode_index"]))
        np.testing.assert_array_equal(ef.load_episode(path)["frames"], old["frames"])


def _record(seed=3, index=0, steps=2):
    return ef.EpisodeRecord(
        frames=np.zeros((steps + 1, 8, 8, 3), np.uint8),
        actions=np.zeros(steps, np.int64),
        rewards=np.zeros(steps, np.float32),
        positions=np.zeros((steps + 1, 2)),
        seed=seed,
        episode_index=index,
        learner_step=0,
        policy="a2c",
    )


def test_episode_files_refuse_bad_files(tmp_path):
    directory = str(tmp_path)
    path = ef.write_episode(directory, _record())
    assert os.path.basename(path) == "episode-0000000003-000000.npz"
    assert ef.load_episode(path)["seed"] == 3
    with pytest.raises(FileExistsError):
        ef.write_episode(directory, _record())
    assert [n for n in os.listdir(directory) if n.startswith(".tmp")] == []

    good = dict(np.load(path))
    missing = os.path.join(directory, ef.episode_filename(3, 1))
    np.savez_compressed(missing, **{k: v for k, v in good.items() if k != "rewards"})
    with pytest.raises(ValueError, match=r"episode-0000000003-000001\.npz.*rewards"):
        ef.load_episode(missing)

    ragged = os.path.join(directory, ef.episode_filename(3, 2))
    np.savez_compressed(ragged, **{**good, "episode_index": np.int64(2), "actions": np.zeros(5)})
    with pytest.raises(ValueError, match=r"episode-0000000003-000002\.npz"):
        ef.load_episode(ragged)
    bad_len = os.path.join(directory, ef.episode_filename(3, 3))
    np.savez_compressed(
        bad_len,
        **{**good, "episode_index": np.int64(3), "actions": np.zeros(5, np.int64)},
    )
    with pytest.raises(ValueError, match=r"000003\.npz.*inconsistent lengths"):
        ef.load_episode(bad_len)

    corrupt = os.path.join(directory, ef.episode_filename(3, 4))
    with open(corrupt, "wb") as f:
        f.write(b"not a zip file")
    with pytest.raises(ValueError, match=r"episode-0000000003-000004\.npz"):
        ef.load_episode(corrupt)


def test_config_variants():
    small = maze_a2c_configs.get_config("cpu_small")
    assert small.total_env_steps // small.env.episode_steps == 3_000
    assert a2c.total_updates(small) == 1_500
    assert maze_a2c_configs.get_config("paper").num_envs > small.num_envs
    with pytest.raises(ValueError, match="nope"):
        maze_a2c_configs.get_config("nope")


def test_sigterm_saves_closes_the_actors_and_the_run_resumes(tmp_path):
    import signal

    config = _tiny_config()
    config.checkpoint_every = 100  # only the final save writes the stopped step
    workdir, episodes_dir = str(tmp_path / "work"), str(tmp_path / "episodes")
    closed = []

    class Preempted:
        """The real collector; SIGTERM arrives while update 1's rollout plays."""

        def __init__(self, apply_fn):
            self.inner = collector_from_config(config, episodes_dir, apply_fn)
            self.num_envs, self.unroll_length = self.inner.num_envs, self.inner.unroll_length

        def rollout(self, params, learner_step, key):
            if learner_step == 1:
                os.kill(os.getpid(), signal.SIGTERM)
            return self.inner.rollout(params, learner_step, key)

        def close(self):
            closed.append(True)

    lines = []
    state = a2c.train(config, Preempted, workdir, num_updates=6, log_fn=lines.append)
    assert int(state.step) == 2 and "SIGTERM: saving step 2 and stopping" in lines
    assert os.listdir(os.path.join(workdir, "checkpoints")) == ["2"]
    assert closed == [True]
    saved = Checkpointer(os.path.join(workdir, "checkpoints"), 0).restore(state)
    for a, b in zip(jax.tree.leaves(saved), jax.tree.leaves(state), strict=True):
        np.testing.assert_array_equal(a, b)
    resumed = a2c.train(
        config,
        lambda fn: collector_from_config(config, episodes_dir, fn),
        workdir,
        num_updates=3,
        log_fn=lines.append,
    )
    assert int(resumed.step) == 3 and "resumed from step 2" in lines
