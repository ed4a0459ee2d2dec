"""Frame VQVAE for first-person maze frames: pixels -> a grid of codes -> pixels.

The first stage of the 3-D maze track (Ozair et al. 2021, appendix): each RGB
frame is compressed to an ``h x w`` grid of codes from ONE shared codebook of
``K`` codes x ``D`` dims (paper: K = 512, D = 64); a later state VQVAE works on
these code grids instead of pixels.

Shapes (B batch, S frame size, n = ``num_downsamples``, h = w = S / 2**n):

* input frames: uint8 [B, S, S, 3] (0..255), fed as ``frames / 255 - 0.5``;
* encoder: n stride-2 4x4 convs, a 3x3 conv, a residual stack, a 1x1 conv to
  ``z`` float32 [B, h, w, D];
* quantiser: ``networks.vector_quantizer.VectorQuantizer`` with one codebook,
  applied to the ``B * h * w`` grid vectors (EMA codes, dead-code restarts);
* decoder: a 3x3 conv, a residual stack, n stride-2 4x4 transposed convs to
  ``recon`` float32 [B, S, S, 3]: UNBOUNDED pixel values on the [0, 1] scale
  (trained by regression towards ``frames / 255``; ``decode_codes`` and
  ``reconstruct`` clip them to [0, 1]).

PSNR: ``psnr(mse) = 10 log10(1 / mse)`` dB with pixels on the [0, 1] scale and
peak 1, which is the same number as [0, 255] pixels with peak 255. It is computed
per frame on the clipped (not rounded) reconstruction and averaged over frames.
"""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np

from networks.residual import ResidualStack
from networks.vector_quantizer import VQ_STATE, VectorQuantizer, VQConfig, VQOutput, lookup

RECONSTRUCTION_LOSSES = ("mse", "l1")


@dataclasses.dataclass(frozen=True)
class FrameVQVAEConfig:
    """Architecture of the frame VQVAE.

    Attributes:
      frame_size: S, frames are [S, S, 3].
      num_downsamples: n stride-2 stages; the code grid is S / 2**n per side.
      hidden: channels of the residual stacks (the last stride-2 stage; earlier
        stages use ``hidden // 2``).
      num_res_blocks: residual blocks per stack (encoder and decoder each).
      res_bottleneck: channels of the 3x3 convolution inside each block.
      vq: quantiser; must have ``num_codebooks == 1`` (one shared codebook).
    """

    frame_size: int = 64
    num_downsamples: int = 2
    hidden: int = 128
    num_res_blocks: int = 2
    res_bottleneck: int = 32
    vq: VQConfig = VQConfig(num_codebooks=1, num_codes=512, code_dim=64)

    def __post_init__(self):
        if self.vq.num_codebooks != 1:
            raise ValueError(f"vq.num_codebooks must be 1, got {self.vq.num_codebooks}")
        if self.num_downsamples < 1 or self.frame_size % (2**self.num_downsamples):
            raise ValueError(
                f"frame_size {self.frame_size} is not divisible by 2**num_downsamples "
                f"(num_downsamples={self.num_downsamples})"
            )

    @property
    def grid_size(self) -> int:
        """h = w, latent positions per side."""
        return self.frame_size // (2**self.num_downsamples)


def check_frames(frames, frame_size: int, name: str = "frames") -> None:
    """Raises ValueError naming ``name`` unless frames is uint8 [B, S, S, 3]."""
    shape, dtype = tuple(np.shape(frames)), getattr(frames, "dtype", None)
    if dtype != np.uint8 or len(shape) != 4 or shape[1:] != (frame_size, frame_size, 3):
        raise ValueError(
            f"{name}: expected uint8 [B, {frame_size}, {frame_size}, 3], got {dtype} {shape}"
        )


def check_codes(codes, grid_size: int, name: str = "codes") -> None:
    """Raises ValueError naming ``name`` unless codes is integer [B, h, h]."""
    shape, dtype = tuple(np.shape(codes)), getattr(codes, "dtype", None)
    if dtype is None or not np.issubdtype(dtype, np.integer) or len(shape) != 3:
        raise ValueError(f"{name}: expected int [B, {grid_size}, {grid_size}], got {dtype} {shape}")
    if shape[1:] != (grid_size, grid_size):
        raise ValueError(f"{name}: expected int [B, {grid_size}, {grid_size}], got {dtype} {shape}")


def to_unit(frames: jax.Array) -> jax.Array:
    """uint8 pixels -> float32 on the [0, 1] scale."""
    return frames.astype(jnp.float32) / 255.0


class FrameEncoder(nn.Module):
    """uint8 frames [B, S, S, 3] -> z float32 [B, h, w, D]."""

    config: FrameVQVAEConfig

    @nn.compact
    def __call__(self, frames: jax.Array) -> jax.Array:
        c = self.config
        x = to_unit(frames) - 0.5
        for i in range(c.num_downsamples):
            width = c.hidden if i == c.num_downsamples - 1 else c.hidden // 2
            x = nn.relu(nn.Conv(width, (4, 4), strides=(2, 2), name=f"down_{i}")(x))
        x = nn.Conv(c.hidden, (3, 3), name="conv_in")(x)
        x = ResidualStack(c.num_res_blocks, c.hidden, c.res_bottleneck, name="stack")(x)
        return nn.Conv(c.vq.code_dim, (1, 1), name="pre_quant")(x)


class FrameDecoder(nn.Module):
    """Quantised grid float32 [B, h, w, D] -> unbounded recon float32 [B, S, S, 3] ([0, 1] scale)."""

    config: FrameVQVAEConfig

    @nn.compact
    def __call__(self, latent: jax.Array) -> jax.Array:
        c = self.config
        x = nn.Conv(c.hidden, (3, 3), name="conv_in")(latent)
        x = ResidualStack(c.num_res_blocks, c.hidden, c.res_bottleneck, name="stack")(x)
        for i in range(c.num_downsamples):
            last = i == c.num_downsamples - 1
            width = 3 if last else c.hidden // 2
            x = nn.ConvTranspose(width, (4, 4), strides=(2, 2), name=f"up_{i}")(x)
            if not last:
                x = nn.relu(x)
        return x + 0.5


class FrameVQVAEOutput(NamedTuple):
    """Outputs of ``FrameVQVAE.__call__``.

    Attributes:
      recon: float32 [B, S, S, 3] unbounded reconstruction on the [0, 1] scale.
      z: float32 [B, h, w, D] encoder output before quantisation.
      indices: int32 [B, h, w] codes.
      vq: the quantiser's output over the ``B * h * w`` grid vectors
        (counts [1, K], perplexity [1], restarts [1], commitment loss).
    """

    recon: jax.Array
    z: jax.Array
    indices: jax.Array
    vq: VQOutput


class FrameVQVAE(nn.Module):
    """Encoder + one-codebook EMA quantiser + decoder.

    Variables: ``params`` and ``vq_state`` (``vq_state["quantizer"]``). Training
    calls need ``mutable=["vq_state"]`` and ``rngs={"vq": key}``.
    """

    config: FrameVQVAEConfig

    def setup(self):
        self.encoder = FrameEncoder(self.config)
        self.quantizer = VectorQuantizer(self.config.vq)
        self.decoder = FrameDecoder(self.config)

    def _quantise(self, z: jax.Array, train: bool) -> tuple[jax.Array, jax.Array, VQOutput]:
        b, h, w, d = z.shape
        vq = self.quantizer(z.reshape(b * h * w, d), train=train)
        return vq.quantized.reshape(b, h, w, d), vq.indices.reshape(b, h, w), vq

    def __call__(self, frames: jax.Array, train: bool = False) -> FrameVQVAEOutput:
        """Training / evaluation forward of uint8 frames [B, S, S, 3]."""
        check_frames(frames, self.config.frame_size)
        z = self.encoder(frames)
        quantized, indices, vq = self._quantise(z, train)
        return FrameVQVAEOutput(self.decoder(quantized), z, indices, vq)

    def encode(self, frames: jax.Array) -> jax.Array:
        """int32 [B, h, w] codes of uint8 frames [B, S, S, 3] (no codebook update)."""
        check_frames(frames, self.config.frame_size)
        return self._quantise(self.encoder(frames), train=False)[1]

    def decode_codes(self, codes: jax.Array) -> jax.Array:
        """float32 [B, S, S, 3] frames in [0, 1] from int codes [B, h, w]."""
        check_codes(codes, self.config.grid_size)
        b, h, w = codes.shape
        codebook = self.quantizer.variables[VQ_STATE]["codebooks"].codebook  # [1, K, D]
        e = lookup(codebook, codes.reshape(b * h * w, 1).astype(jnp.int32))
        return jnp.clip(self.decoder(e.reshape(b, h, w, -1)), 0.0, 1.0)

    def reconstruct(self, frames: jax.Array) -> jax.Array:
        """float32 [B, S, S, 3] in [0, 1]: decode(encode(frames)), clipped."""
        return jnp.clip(self(frames, train=False).recon, 0.0, 1.0)


def frame_mse(frames: jax.Array, recon: jax.Array) -> jax.Array:
    """float32 [B] per-frame MSE of the clipped recon [B, S, S, 3] ([0, 1] scale)
    against uint8 frames [B, S, S, 3] (mean over pixels and channels)."""
    err = jnp.clip(recon, 0.0, 1.0) - to_unit(frames)
    return jnp.mean(err**2, axis=(1, 2, 3))


def psnr(mse: jax.Array, peak: float = 1.0) -> jax.Array:
    """PSNR in dB, ``10 log10(peak^2 / mse)``; mse floored at 1e-10 (at most 100 dB at peak 1)."""
    return 10.0 * jnp.log10(peak**2 / jnp.maximum(mse, 1e-10))


def reconstruction_loss(
    frames: jax.Array, recon: jax.Array, kind: str = "mse", weights: jax.Array | None = None
) -> jax.Array:
    """Training loss of the unclipped recon [B, S, S, 3] against uint8 frames.

    ``kind``: "mse" (mean squared error) or "l1" (mean absolute error), both on
    the [0, 1] scale, mean over pixels and channels; weighted mean over the batch
    with ``weights`` float [B] (padded rows 0).
    """
    err = recon - to_unit(frames)
    if kind == "mse":
        per = jnp.mean(err**2, axis=(1, 2, 3))
    elif kind == "l1":
        per = jnp.mean(jnp.abs(err), axis=(1, 2, 3))
    else:
        raise ValueError(f"reconstruction loss {kind!r} not in {RECONSTRUCTION_LOSSES}")
    if weights is None:
        return jnp.mean(per)
    return jnp.sum(per * weights) / jnp.maximum(jnp.sum(weights), 1.0)
