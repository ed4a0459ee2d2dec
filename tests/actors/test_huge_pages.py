"""Moving a CPU buffer onto transparent huge pages (``actors.mcts.huge_pages``)."""

import platform
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from actors import mcts
from actors.mcts import huge_pages, toy_models, tree_reuse


def _collapse_supported() -> bool:
    """Linux >= 6.1 (MADV_COLLAPSE) with THP not ``never``."""
    if not sys.platform.startswith("linux"):
        return False
    try:
        major, minor = (int(x) for x in platform.release().split(".")[:2])
        with open("/sys/kernel/mm/transparent_hugepage/enabled") as f:
            mode = f.read()
    except (OSError, ValueError):
        return False
    return (major, minor) >= (6, 1) and "[never]" not in mode


def _anon_huge_kb() -> int:
    with open("/proc/self/smaps_rollup") as f:
        for line in f:
            if line.startswith("AnonHugePages:"):
                return int(line.split()[1])
    return 0


def test_a_large_buffer_keeps_its_contents_and_moves_onto_huge_pages():
    n = 3 * huge_pages.HUGE_PAGE // 4 + 123  # ~6 MB of float32, not page-aligned in size
    x = jnp.arange(n, dtype=jnp.float32) * 0.5
    before = np.asarray(x).copy()
    huge_before = _anon_huge_kb() if sys.platform.startswith("linux") else 0
    moved = huge_pages.back_with_huge_pages(x)
    np.testing.assert_array_equal(np.asarray(x), before)
    np.testing.assert_array_equal(np.asarray(x + 1.0), before + 1.0)  # still a live buffer
    if not _collapse_supported():
        pytest.skip("no MADV_COLLAPSE here (Linux >= 6.1 with THP enabled)")
    assert moved >= huge_pages.HUGE_PAGE and moved % huge_pages.HUGE_PAGE == 0
    assert moved <= x.nbytes
    assert _anon_huge_kb() - huge_before >= moved // 1024


def test_small_buffers_and_the_off_switch_move_nothing(monkeypatch):
    assert huge_pages.back_with_huge_pages(jnp.ones(1000)) == 0
    monkeypatch.setenv(huge_pages.ENV_SWITCH, "0")
    assert not huge_pages.enabled()
    assert huge_pages.back_with_huge_pages(jnp.ones(4 * huge_pages.HUGE_PAGE // 4)) == 0


def test_a_reused_tree_on_huge_pages_gives_the_fresh_trees_search():
    model = toy_models.random_stochastic_model(seed=3, num_states=7, num_actions=4, num_chance=3)
    # 64 KB afterstate rows: a 6.5 MB second buffer for 4 roots x 25 nodes
    dec, cha = toy_models.two_buffer_fns(model, extra_width=16384)

    def search(key, ids, tree_workspace):
        root = model.root(ids)
        return mcts.stochastic_muzero_policy(
            None, key, root, dec, cha, 24, tree_workspace=tree_workspace
        )

    reused = tree_reuse.ReusedTreeSearch(search, batch_of=lambda key, ids: ids.shape[0])
    fresh = jax.jit(lambda key, ids: search(key, ids, None))
    for seed in range(3):
        args = (jax.random.PRNGKey(seed), jnp.asarray([seed, 1, 4, 6], jnp.int32))
        got, want = reused(*args), fresh(*args)
        np.testing.assert_array_equal(got.visit_counts, want.visit_counts)
        np.testing.assert_array_equal(got.qvalues, want.qvalues)
    if _collapse_supported():
        assert reused.huge_page_bytes >= huge_pages.HUGE_PAGE  # the new workspace was moved
