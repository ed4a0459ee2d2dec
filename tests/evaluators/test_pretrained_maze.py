"""The committed maze models load and run on a freshly recorded episode of our own env."""

from __future__ import annotations

import os

import numpy as np
import pytest

from envs.maze.recording import record_random_episode
from evaluators import frame_vqvae_report
from evaluators.mbre import (
    model_samplers,  # noqa: F401  (registers the specs)
    samplers,
)
from learners.frame_vqvae.encoding import FrameCoder
from tests.conftest import REPO_ROOT

FRAME = os.path.join(REPO_ROOT, "pretrained", "maze_frame_vqvae_cpu_small")
MAZE_VQ = os.path.join(REPO_ROOT, "pretrained", "maze_vq_cpu_small")
SEED = 12345  # not one of the data set's env seeds (0-7)


@pytest.fixture(scope="module")
def episode():
    return record_random_episode(seed=SEED, steps=12)


def test_pretrained_frame_vqvae_reconstructs_unseen_frames(episode):
    coder = FrameCoder(FRAME).load()
    assert coder.step == max(int(d) for d in os.listdir(os.path.join(FRAME, "checkpoints")))
    codes = coder.encode(episode.frames)
    assert codes.shape == (13, 16, 16) and codes.max() < 512
    m = frame_vqvae_report.reconstruction_metrics(episode.frames, coder.decode(codes))
    # 29.95 dB on the test split; a new maze layout of the same family stays close.
    assert m["psnr_of_mean_mse"] > 25.0, m


def test_pretrained_maze_vq_samples_continuations(episode):
    spec = f"maze_vq,run={MAZE_VQ},frame_vqvae={FRAME}"
    sampler = samplers.make_sampler(spec)
    t0, t_max, k = 4, 12, 2
    out = sampler.sample(episode.frames[:t0], episode.actions, k, t_max, np.random.default_rng(0))
    assert out.shape == (k, t_max, 64, 64, 3) and out.dtype == np.uint8
    np.testing.assert_array_equal(
        out[:, :t0], np.broadcast_to(episode.frames[:t0], out[:, :t0].shape)
    )
    again = sampler.sample(episode.frames[:t0], episode.actions, k, t_max, np.random.default_rng(0))
    np.testing.assert_array_equal(out, again)  # seeded
    assert not np.array_equal(out[0, t0:], out[1, t0:])  # k distinct samples


def test_pretrained_maze_vq_reconstructs_an_unseen_episode(episode):
    sampler = samplers.make_sampler(f"maze_vq,run={MAZE_VQ},frame_vqvae={FRAME}")
    out = sampler.reconstruct(episode.frames, episode.actions)
    psnr = {}
    for kind, r in out.items():
        assert r.frames.shape == episode.frames.shape and r.frames.dtype == np.uint8
        mse = np.mean((r.frames / 255.0 - episode.frames / 255.0) ** 2)
        psnr[kind] = 10 * np.log10(1 / mse)
    # test split (MBRE run, BENCHMARKS.md): frame VQVAE ~30 dB, through the state VQVAE ~20 dB;
    # the state VQVAE's 32 latents per step keep less than the 256 frame codes they encode.
    assert psnr["frame_vqvae"] > 25.0 and psnr["state_vqvae_posterior"] > 15.0, psnr
    assert psnr["state_vqvae_posterior"] < psnr["frame_vqvae"], psnr
