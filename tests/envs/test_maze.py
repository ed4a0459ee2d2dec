"""Tests of the first-person maze environment (``envs.maze``).

Kept fast: short step sequences, module-scoped environments, one full 128-step
episode. Rewards are exercised by teleporting the walker onto objects.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from envs.maze import NUM_ACTIONS, Action, MazeConfig, MazeEnv
from envs.maze import __main__ as maze_cli
from envs.maze.actions import CONTROLS, controls_for
from envs.maze.environment import derive_seeds

SHORT = 12  # steps in the short determinism checks


@pytest.fixture(scope="module")
def env() -> MazeEnv:
    environment = MazeEnv(seed=5)
    yield environment
    environment.close()


def _teleport(environment: MazeEnv, world_position) -> None:
    """Puts the walker's ball at rest on the floor at ``world_position`` (x, y, ...)."""
    x, y = np.asarray(world_position, dtype=np.float64)[:2]
    environment.walker.set_pose(environment.physics, position=np.array([x, y, 0.0]))
    environment.physics.data.qvel[:] = 0.0


def _run(environment: MazeEnv, actions) -> tuple[np.ndarray, np.ndarray]:
    frames = [environment.reset().observation["pixels"]]
    rewards = []
    for action in actions:
        timestep = environment.step(action)
        frames.append(timestep.observation["pixels"])
        rewards.append(timestep.reward)
    return np.stack(frames), np.array(rewards, dtype=np.float32)


def _scripted_with_pickups(environment: MazeEnv, actions) -> tuple[np.ndarray, np.ndarray]:
    """Random actions, with a teleport onto apple 0 after step 3 and onto the
    goal after step 7, so targets are activated in the run."""
    frames = [environment.reset().observation["pixels"]]
    rewards = []
    for t, action in enumerate(actions):
        if t == 3:
            _teleport(environment, environment.task.apple_positions[0])
        if t == 7:
            _teleport(environment, environment.task.goal_position)
        timestep = environment.step(action)
        frames.append(timestep.observation["pixels"])
        rewards.append(timestep.reward)
    return np.stack(frames), np.array(rewards, dtype=np.float32)


def test_same_seed_gives_identical_frames_and_rewards(env):
    actions = np.random.default_rng(0).integers(NUM_ACTIONS, size=SHORT)
    frames_a, rewards_a = _run(env, actions)
    other = MazeEnv(seed=5)
    frames_b, rewards_b = _run(other, actions)
    other.close()
    np.testing.assert_array_equal(frames_a, frames_b)
    np.testing.assert_array_equal(rewards_a, rewards_b)
    assert frames_a.std() > 5  # the camera sees something, not a blank image


def test_different_seeds_give_different_mazes(env):
    env.reset()
    other = MazeEnv(seed=6)
    first_other = other.reset().observation["pixels"]
    assert other.maze_layout != env.maze_layout
    assert not np.array_equal(first_other, env.reset().observation["pixels"])
    other.close()
    assert derive_seeds(5) != derive_seeds(6)


def test_successive_episodes_draw_new_mazes(env):
    env.reset()
    first = env.maze_layout
    env.reset()
    assert env.maze_layout != first


def test_specs_validate_timesteps(env):
    spec = env.observation_spec()
    assert spec["pixels"].shape == (64, 64, 3) and spec["pixels"].dtype == np.uint8
    timestep = env.reset()
    assert timestep.first()
    for name, value in timestep.observation.items():
        spec[name].validate(value)
    assert set(timestep.observation) == set(spec)
    env.action_spec().validate(np.int64(Action.FORWARD))
    assert env.action_spec().num_values == NUM_ACTIONS == 6
    timestep = env.step(Action.FORWARD)
    for name, value in timestep.observation.items():
        spec[name].validate(value)
    env.reward_spec().validate(timestep.reward)
    env.discount_spec().validate(timestep.discount)
    assert timestep.reward.dtype == np.float32


def test_episode_is_128_steps_then_truncates(env):
    assert env.config.episode_steps == 128
    env.reset()
    rng = np.random.default_rng(1)
    rewards = []
    for t in range(128):
        timestep = env.step(rng.integers(NUM_ACTIONS))
        rewards.append(float(timestep.reward))
        assert timestep.discount == 1.0
        if t < 127:
            assert timestep.mid(), f"step {t + 1} ended early"
    assert timestep.last() and timestep.discount == 1.0  # truncation, not termination
    # Rewards are sums of apples (+1) and goals (+10): non-negative integers.
    rewards = np.array(rewards)
    assert np.all(rewards >= 0) and np.all(rewards == np.round(rewards))
    apples = int((~env.task.apples_remaining).sum())
    assert rewards.sum() == 10 * env.task.goals_reached + apples
    assert env.step(Action.NOOP).first()  # stepping after LAST starts a new episode


def test_apple_gives_one_once_and_goal_gives_ten_and_teleports(env):
    env.reset()
    assert env.step(Action.NOOP).reward == 0.0
    apple = env.task.apple_positions[0]
    goal = env.task.goal_position
    assert np.linalg.norm(apple[:2] - goal[:2]) >= env.config.cell_size - 1e-9
    _teleport(env, apple)
    assert env.step(Action.NOOP).reward == 1.0
    assert not env.task.apples_remaining[0]
    _teleport(env, apple)
    assert env.step(Action.NOOP).reward == 0.0  # an apple pays once per episode
    _teleport(env, goal)
    timestep = env.step(Action.NOOP)
    assert timestep.reward == 10.0 and timestep.mid()
    assert env.task.goals_reached == 1
    assert np.linalg.norm(timestep.observation["position"] - goal[:2]) >= env.config.cell_size / 2
    _teleport(env, goal)
    assert env.step(Action.NOOP).reward == 10.0  # the goal repeats


def test_action_table_and_its_effect_on_the_walker(env):
    assert CONTROLS.shape == (NUM_ACTIONS, 2)
    np.testing.assert_array_equal(controls_for(Action.NOOP), [0.0, 0.0])
    np.testing.assert_array_equal(controls_for(Action.FORWARD), [-1.0, 0.0])
    np.testing.assert_array_equal(controls_for(Action.TURN_LEFT), [0.0, -1.0])
    np.testing.assert_array_equal(controls_for(Action.FORWARD_RIGHT), [-1.0, 1.0])

    def effect(action, steps=2):
        start = env.reset().observation
        for _ in range(steps):
            end = env.step(action).observation
        heading = np.array([np.cos(start["yaw"]), np.sin(start["yaw"])])
        advance = float(np.dot(end["position"] - start["position"], heading))
        turn = float(np.angle(np.exp(1j * (end["yaw"] - start["yaw"]))))
        return advance, turn

    advance, turn = effect(Action.NOOP)
    assert abs(advance) < 1e-3 and abs(turn) < 1e-3
    advance, turn = effect(Action.FORWARD)
    assert advance > 0.2 and abs(turn) < 0.05
    _, turn = effect(Action.TURN_LEFT)
    assert turn > np.radians(20)
    _, turn = effect(Action.TURN_RIGHT)
    assert turn < -np.radians(20)


def test_vectorised_targets_match_stock_targets():
    actions = np.random.default_rng(2).integers(NUM_ACTIONS, size=SHORT)
    runs = {}
    for vectorised in (True, False):
        environment = MazeEnv(MazeConfig(vectorised_targets=vectorised), seed=11)
        runs[vectorised] = _scripted_with_pickups(environment, actions)
        environment.close()
    np.testing.assert_array_equal(runs[True][0], runs[False][0])
    np.testing.assert_array_equal(runs[True][1], runs[False][1])
    assert set(runs[True][1].tolist()) >= {1.0, 10.0}  # both kinds of target fired


def test_cli_writes_valid_npz_and_png(tmp_path, capsys):
    out, png = tmp_path / "episode.npz", tmp_path / "frames.png"
    assert maze_cli.main(["--seed", "3", "--steps", "5", "--out", str(out), "--png", str(png)]) == 0
    with np.load(out) as data:
        assert data["frames"].shape == (6, 64, 64, 3) and data["frames"].dtype == np.uint8
        assert data["actions"].shape == (5,) and data["actions"].dtype == np.int64
        assert data["rewards"].shape == (5,) and data["rewards"].dtype == np.float32
        assert np.all((data["actions"] >= 0) & (data["actions"] < NUM_ACTIONS))
    assert png.stat().st_size > 1000
    assert "wrote" in capsys.readouterr().out


@pytest.mark.parametrize("bad", [6, -1, 1.5, "forward", np.array([1, 2])])
def test_bad_action_is_rejected_by_name(env, bad):
    env.reset()
    with pytest.raises(ValueError, match="action"):
        env.step(bad)


def test_bad_config_and_seed_are_rejected_by_name():
    with pytest.raises(ValueError, match="bogus"):
        MazeConfig.from_dict({"bogus": 1})
    with pytest.raises(ValueError, match="colour"):
        MazeConfig().replace(colour="red")
    with pytest.raises(ValueError, match="maze_size"):
        MazeConfig(maze_size=10)
    with pytest.raises(ValueError, match="control_timestep"):
        MazeConfig(control_timestep=0.0123)
    with pytest.raises(ValueError, match="texture_style"):
        MazeConfig(texture_style="style_99")
    with pytest.raises(ValueError, match="seed"):
        MazeEnv(seed=-1)
    with pytest.raises(dataclasses.FrozenInstanceError):
        MazeConfig().maze_size = 13  # type: ignore[misc]
