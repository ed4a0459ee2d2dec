"""GECO (Rezende & Viola 2018): a reconstruction constraint with a learned
Lagrange multiplier.

Constraint ``C = distortion - tolerance`` with distortion the per-pixel MSE on
[0, 1] pixels (mean over pixels, channels, frames and batch) and the tolerance
set from a target PSNR: ``tolerance = 10 ** (-psnr / 10)`` (peak 1), e.g.
25 dB -> 3.162e-3, 33 dB -> 5.012e-4.

Loss: ``KL + lambda * C`` with ``lambda`` held fixed (no gradient) in the step;
with ``normalise`` (default) it is divided by ``1 + lambda``, i.e.
``(KL + lambda * C) / (1 + lambda)``: the same minimiser and gradient direction
for a given lambda, but a loss and gradient scale that stay bounded while lambda
runs to 1e4-1e6 (KL is in nats per frame, C a per-pixel MSE). Unnormalised, a
global-norm gradient clip (``optim.grad_clip``) clips every step once lambda is
large, which stalled training (measured: MSE 0.044 after 60 steps against the
LSTM's 0.022 at the same step).
After each step (``update``)::

    C_ma    <- C                                    (first step)
    C_ma    <- ma_decay * C_ma + (1 - ma_decay) * C (later steps)
    lambda  <- clip(lambda * exp(lambda_lr * C_ma), lambda_min, lambda_max)

so lambda grows while the distortion is above tolerance and shrinks below it.
"""

from __future__ import annotations

import dataclasses

import flax.struct
import jax
import jax.numpy as jnp


def psnr_to_mse(psnr_db: float) -> float:
    """Per-pixel MSE on [0, 1] pixels (peak 1) of a PSNR in dB: 10 ** (-psnr / 10)."""
    return float(10.0 ** (-float(psnr_db) / 10.0))


@dataclasses.dataclass(frozen=True)
class GecoSpec:
    """Hyper-parameters of the multiplier.

    Attributes:
      tolerance: per-pixel MSE the distortion must stay under ([0, 1] pixels).
      lambda_init: initial multiplier.
      lambda_lr: rate of the multiplicative update (per unit of C_ma, per step).
      ma_decay: decay of the constraint's moving average.
      lambda_min, lambda_max: clip range of the multiplier.
      normalise: divide the loss by ``1 + lambda`` (see the module docstring).
    """

    tolerance: float
    lambda_init: float = 1.0
    lambda_lr: float = 10.0
    ma_decay: float = 0.99
    lambda_min: float = 1e-6
    lambda_max: float = 1e6
    normalise: bool = True

    @classmethod
    def from_psnr(cls, target_psnr: float, **kwargs) -> GecoSpec:
        return cls(tolerance=psnr_to_mse(target_psnr), **kwargs)


@flax.struct.dataclass
class GecoState:
    """lam: float32 [] multiplier; c_ma: float32 [] moving average of C."""

    lam: jax.Array
    c_ma: jax.Array


def init_state(spec: GecoSpec) -> GecoState:
    return GecoState(lam=jnp.float32(spec.lambda_init), c_ma=jnp.float32(0.0))


def update(state: GecoState, constraint: jax.Array, first: jax.Array, spec: GecoSpec) -> GecoState:
    """One multiplier update from this step's constraint C (float32 []); ``first``
    (bool []) starts the moving average at C."""
    c_ma = jnp.where(
        first, constraint, spec.ma_decay * state.c_ma + (1 - spec.ma_decay) * constraint
    )
    lam = jnp.clip(state.lam * jnp.exp(spec.lambda_lr * c_ma), spec.lambda_min, spec.lambda_max)
    return GecoState(lam=lam.astype(jnp.float32), c_ma=c_ma.astype(jnp.float32))
