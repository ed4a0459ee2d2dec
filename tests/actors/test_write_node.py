"""The in-place node write (C++ streaming stores for large rows) against XLA's update."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from actors.mcts import base, native_build, policies, toy_models, write_node

needs_native = pytest.mark.skipif(
    jax.default_backend() != "cpu" or native_build.compiler() is None,
    reason="the C++ kernel is built with the machine's C++ compiler, for XLA:CPU",
)
WIDE = write_node.MIN_NATIVE_ROW_BYTES // 4  # float32 / int32 entries in a row the kernel writes


def _compiled(fn, *args, **options):
    return jax.jit(fn).lower(*args).compile(compiler_options=options or None)


@needs_native
@pytest.mark.parametrize("runtime", ["default", "legacy"])
@pytest.mark.parametrize("dtype", [np.float32, np.int32, np.uint8])
@pytest.mark.parametrize("index", [0, 3, 4, -1, 9])  # N = 5: -1 is the last node, 9 clamps to it
def test_native_write_equals_dynamic_update_slice(runtime, dtype, index):
    assert write_node.native_status().startswith("native")
    rng = np.random.default_rng(index + 1)
    width = write_node.MIN_NATIVE_ROW_BYTES // np.dtype(dtype).itemsize
    buffer = rng.integers(0, 100, size=(3, 5, 2, width // 2)).astype(dtype)
    rows = rng.integers(100, 200, size=(3, 2, width // 2)).astype(dtype)
    options = {"xla_cpu_use_thunk_runtime": False} if runtime == "legacy" else {}
    compiled = _compiled(write_node.write_node, buffer, rows, index, **options)
    assert "vqm_write_node" in compiled.as_text()
    got = np.asarray(compiled(buffer, rows, index))
    want = np.asarray(write_node.reference(buffer, rows, index))
    np.testing.assert_array_equal(got, want)
    changed = np.any(got != buffer, axis=(0, 2, 3))
    assert changed.sum() == 1 and changed[index % 5 if index < 0 else min(index, 4)]


@needs_native
def test_repeated_writes_in_a_loop_update_the_carried_buffer_in_place():
    batch, nodes = 4, 64

    def fill(rows):  # the buffer is made inside, so nothing forces a copy of an argument
        def body(i, buf):
            return write_node.write_node(buf, rows * (i + 1), i)

        return jax.lax.fori_loop(0, nodes, body, jnp.zeros((batch, nodes, WIDE), jnp.float32))

    rows = jnp.arange(batch * WIDE, dtype=jnp.float32).reshape(batch, WIDE)
    compiled = _compiled(fill, rows, xla_cpu_use_thunk_runtime=False)
    hlo = compiled.as_text()
    assert "vqm_write_node" in hlo
    assert not any(" copy(" in line and f"{nodes},{WIDE}]" in line for line in hlo.splitlines())
    got = np.asarray(compiled(rows))
    want = np.asarray(rows)[:, None, :] * np.arange(1, nodes + 1, dtype=np.float32)[None, :, None]
    np.testing.assert_array_equal(got, want)


def test_small_rows_and_the_switch_off_lower_to_xla(monkeypatch):
    small = jnp.zeros((2, 3, 8), jnp.float32)
    hlo = _compiled(write_node.write_node, small, jnp.ones((2, 8)), 1).as_text()
    assert "vqm_write_node" not in hlo and "dynamic-update-slice" in hlo
    monkeypatch.setenv("VQM_NATIVE_KERNELS", "0")
    assert write_node.native_status() == "xla: VQM_NATIVE_KERNELS=0"
    wide = jnp.zeros((2, 3, WIDE), jnp.float32)
    hlo = _compiled(write_node.write_node, wide, jnp.ones((2, WIDE)), 1).as_text()
    assert "vqm_write_node" not in hlo


def test_eager_and_vmapped_calls_write_the_same_rows():
    buffer = np.zeros((2, 3, 4, WIDE), np.float32)  # vmapped over the leading axis
    rows = np.ones((2, 3, WIDE), np.float32)
    got = jax.vmap(write_node.write_node, in_axes=(0, 0, None))(buffer, rows, 2)
    want = buffer.copy()
    want[:, :, 2] = 1.0
    np.testing.assert_array_equal(np.asarray(got), want)
    eager = write_node.write_node(buffer[0], rows[0] * 2, 0)
    assert np.asarray(eager)[:, 0].min() == 2.0 and np.asarray(eager)[:, 1:].max() == 0.0


def test_bad_arguments_name_the_argument():
    buffer = jnp.zeros((2, 3, 5))
    with pytest.raises(ValueError, match="buffer must be"):
        write_node.write_node(jnp.zeros((4,)), jnp.zeros((4,)), 0)
    with pytest.raises(ValueError, match="rows must have shape"):
        write_node.write_node(buffer, jnp.zeros((2, 4)), 0)
    with pytest.raises(ValueError, match="index must be an integer scalar"):
        write_node.write_node(buffer, jnp.zeros((2, 5)), jnp.array([1, 2]))
    with pytest.raises(ValueError, match="index must be an integer scalar"):
        write_node.write_node(buffer, jnp.zeros((2, 5)), 1.0)


class _WideEmbeddings:
    """A toy model whose embeddings are 4 KB rows holding the state id (the search's
    embedding buffer then goes through the C++ write); it reads the id back from the
    last entry, so a wrong or partial write changes the search."""

    def __init__(self, model):
        self.model = model

    @staticmethod
    def _wide(ids):
        return jnp.broadcast_to(ids.astype(jnp.float32)[:, None], (ids.shape[0], WIDE))

    @staticmethod
    def _id(emb):
        return emb[:, -1].astype(jnp.int32)

    def root(self, ids):
        r = self.model.root(ids)
        return base.RootFnOutput(
            prior_logits=r.prior_logits, value=r.value, embedding=self._wide(r.embedding)
        )

    def decision_fn(self, params, key, action, emb):
        out, after = self.model.decision_fn(params, key, action, self._id(emb))
        return out, self._wide(after)

    def chance_fn(self, params, key, code, emb):
        out, nxt = self.model.chance_fn(params, key, code, self._id(emb))
        return out, self._wide(nxt)


@needs_native
@pytest.mark.parametrize("chance_mode", ["neutral", "adversarial"])
def test_search_with_wide_embeddings_matches_the_xla_write(chance_mode, monkeypatch):
    model = toy_models.random_stochastic_model(seed=3, num_states=7, num_actions=5, num_chance=3)
    results = {}
    for native in ("1", "0"):
        monkeypatch.setenv("VQM_NATIVE_KERNELS", native)
        for name, m in (("wide", _WideEmbeddings(model)), ("ids", model)):
            fn = jax.jit(
                lambda key, m=m: policies.stochastic_muzero_policy(
                    None,
                    key,
                    m.root(jnp.arange(6) % 7),
                    decision_recurrent_fn=m.decision_fn,
                    chance_recurrent_fn=m.chance_fn,
                    num_simulations=120,
                    chance_mode=chance_mode,
                    dirichlet_fraction=0.0,
                )
            )
            results[native, name] = fn(jax.random.PRNGKey(0))
    base_out = results["0", "ids"]
    for out in results.values():
        np.testing.assert_array_equal(
            np.asarray(out.action_weights), np.asarray(base_out.action_weights)
        )
        np.testing.assert_array_equal(
            np.asarray(out.search_tree.node_values), np.asarray(base_out.search_tree.node_values)
        )
    ids = np.asarray(base_out.search_tree.embeddings)
    wide = np.asarray(results["1", "wide"].search_tree.embeddings)
    np.testing.assert_array_equal(wide, np.broadcast_to(ids[..., None], ids.shape + (WIDE,)))
