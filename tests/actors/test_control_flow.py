"""run_if / update_if / switch_update (actors.mcts.cpu.control_flow): lax.cond / lax.switch
semantics, and only the selected branch runs."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from actors.mcts.cpu import control_flow


def _counted(calls, name, value):
    """A branch returning ``value`` that records each evaluation in ``calls[name]``."""

    def fn():
        jax.debug.callback(lambda: calls.__setitem__(name, calls.get(name, 0) + 1))
        return value

    return fn


@pytest.mark.parametrize("pred", [True, False])
def test_run_if_matches_cond(pred):
    x = jnp.arange(6.0).reshape(2, 3)
    fn = lambda: {"a": x * 2.0, "b": (x.sum(), None)}  # noqa: E731
    default = {"a": jnp.zeros_like(x), "b": (jnp.float32(-1.0), None)}
    got = jax.jit(lambda p: control_flow.run_if(p, fn, default))(pred)
    want = jax.lax.cond(pred, fn, lambda: default)
    jax.tree_util.tree_map(np.testing.assert_array_equal, got, want)


@pytest.mark.parametrize("pred, runs", [(True, 1), (False, 0)])
def test_run_if_evaluates_fn_at_most_once(pred, runs):
    calls = {}
    out = jax.jit(
        lambda p: control_flow.run_if(p, _counted(calls, "fn", jnp.int32(7)), jnp.int32(0))
    )(pred)
    jax.effects_barrier()
    assert int(out) == (7 if pred else 0)
    assert calls.get("fn", 0) == runs


def test_run_if_under_vmap_selects_per_row():
    xs = jnp.arange(4.0)
    preds = jnp.array([True, False, True, False])
    got = jax.vmap(lambda p, x: control_flow.run_if(p, lambda: x * 3.0, -x))(preds, xs)
    np.testing.assert_array_equal(got, [0.0, -1.0, 6.0, -3.0])


@pytest.mark.parametrize("rows", [1, 64])
@pytest.mark.parametrize("pred", [True, False])
def test_update_if_updates_the_carry_only_when_asked(rows, pred):
    buf = jnp.zeros((4, 3))
    fn = lambda c, v: (c[0].at[1].set(v), c[1] + 1)  # noqa: E731
    update = lambda p: control_flow.update_if(p, fn, (buf, 0), (jnp.ones(3),), rows=rows)  # noqa: E731
    got = jax.jit(update)(pred)
    want = (buf.at[1].set(1.0), 1) if pred else (buf, 0)
    jax.tree_util.tree_map(np.testing.assert_array_equal, got, want)
    hlo = jax.jit(update).lower(pred).as_text()
    assert ("stablehlo.case" in hlo) == (rows <= control_flow.SMALL_BATCH)


def test_update_if_reads_the_rows_from_the_carry():
    assert control_flow.rows_of((jnp.float32(1.0), {"a": jnp.zeros((5, 2))})) == 5
    assert control_flow.rows_of((jnp.float32(1.0), None)) == 1


@pytest.mark.parametrize("index", [-1, 0, 1, 2, 5])
def test_switch_update_matches_lax_switch_and_runs_only_the_selected_branch(index):
    calls = {}

    def branch(k):
        def fn(carry, x):
            jax.debug.callback(lambda: calls.__setitem__(k, calls.get(k, 0) + 1))
            return carry.at[k].add(x)

        return fn

    branches = [branch(k) for k in range(3)]
    carry, x = jnp.zeros(3), jnp.float32(2.0)
    got = jax.jit(lambda i: control_flow.switch_update(i, branches, carry, (x,)))(index)
    jax.effects_barrier()
    assert calls == {min(max(index, 0), 2): 1}
    np.testing.assert_array_equal(got, jax.lax.switch(index, branches, carry, x))
