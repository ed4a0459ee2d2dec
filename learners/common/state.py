"""The training states the learners checkpoint (Orbax stores them by field name)."""

from __future__ import annotations

from typing import Any

import flax.struct
import jax


@flax.struct.dataclass
class TrainState:
    """step int32 [] (optimiser steps taken), params, opt_state (optax)."""

    step: jax.Array
    params: Any
    opt_state: Any


@flax.struct.dataclass
class VQTrainState:
    """step int32 [], params, vq_state (the ``"vq_state"`` collection: EMA
    codebooks), opt_state."""

    step: jax.Array
    params: Any
    vq_state: Any
    opt_state: Any
