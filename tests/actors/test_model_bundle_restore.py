"""Agents restore a run's step and parameters only: no optimiser, no learner module,
the newest readable step (a corrupt newer one is named and skipped)."""

from __future__ import annotations

import logging
import os
import shutil
import subprocess
import sys

import jax
import numpy as np
import optax
import pytest

from actors.agents.model_bundle import ModelBundle
from runstore.checkpoints import Checkpointer, UnreadableCheckpointError
from runstore.restore import restore_into
from runstore.runs import checkpoint_steps
from tests.checkpoint_damage import damage_step
from tests.conftest import REPO_ROOT

PRETRAINED = os.path.join(REPO_ROOT, "pretrained", "transition_vq_hybrid_cpu_trunk")
STEP = checkpoint_steps(PRETRAINED)[-1]  # the committed step
NEWER = STEP + 1


def test_params_equal_the_full_restore_and_no_optimiser_is_built(monkeypatch):
    from learners.transition.learner import TransitionLearner
    from runstore.runs import find_run

    run = find_run(PRETRAINED)
    learner = TransitionLearner(run.config())
    full, _ = restore_into(run.checkpoints, learner.init(learner.dummy_batch()))

    def no_optimiser(*args, **kwargs):
        raise AssertionError("an optimiser was built to load an agent's model")

    for name in ("adam", "adamw", "chain", "rmsprop"):
        monkeypatch.setattr(optax, name, no_optimiser)
    bundle = ModelBundle.load(PRETRAINED)
    assert bundle.step == int(full.step) == STEP and bundle.path == "vq_hybrid"
    want = jax.tree_util.tree_flatten_with_path(full.params)[0]
    got = jax.tree_util.tree_flatten_with_path(bundle.params)[0]
    assert [p for p, _ in got] == [p for p, _ in want]
    for (_, a), (_, b) in zip(got, want, strict=True):
        assert a.dtype == b.dtype
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


def test_loading_an_agent_imports_no_learner_module():
    code = (
        "import sys\n"
        "from actors.agents.model_bundle import ModelBundle\n"
        f"bundle = ModelBundle.load({PRETRAINED!r})\n"
        "bundle.root([[0] * 72])\n"
        "print(sorted(m for m in sys.modules if m.split('.')[0] == 'learners'))\n"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], cwd=REPO_ROOT, capture_output=True, text=True, check=True
    )
    assert out.stdout.strip().splitlines()[-1] == "[]", out.stdout


@pytest.fixture()
def two_step_run(tmp_path):
    """A copy of the pretrained run with a second, newest step NEWER (same arrays)."""
    run = tmp_path / "run"
    shutil.copytree(PRETRAINED, run, ignore=shutil.ignore_patterns("report_*", "*.md"))
    ckpt = Checkpointer(str(run / "checkpoints"), 0, async_save=False)
    tree = ckpt.restore_raw(STEP)
    ckpt.save(NEWER, {**tree, "step": np.asarray(NEWER, np.int32)})
    ckpt.close()
    return run


def test_a_corrupt_newest_step_is_named_and_the_previous_one_loaded(two_step_run, caplog):
    assert ModelBundle.load(str(two_step_run)).step == NEWER
    bad = two_step_run / "checkpoints" / str(NEWER)
    damage_step(str(bad), "truncate")
    with caplog.at_level(logging.WARNING):
        bundle = ModelBundle.load(str(two_step_run))
    assert bundle.step == STEP
    assert any(
        f"checkpoint step {NEWER} ({bad}) is unreadable" in r.getMessage()
        and r.getMessage().endswith(f"falling back to step {STEP}")
        for r in caplog.records
    ), [r.getMessage() for r in caplog.records]
    assert bad.is_dir()  # a loader never moves a run's files
    with pytest.raises(UnreadableCheckpointError, match=f"checkpoint step {NEWER} \\({bad}\\)"):
        ModelBundle.load(str(bad))  # the step folder asked for, and no other


def test_no_readable_step_is_an_error_naming_the_step_folder(two_step_run):
    for step in (STEP, NEWER):
        damage_step(str(two_step_run / "checkpoints" / str(step)), "garble")
    bad = two_step_run / "checkpoints" / str(NEWER)
    with pytest.raises(UnreadableCheckpointError, match=f"checkpoint step {NEWER} \\({bad}\\)"):
        ModelBundle.load(str(two_step_run))
