"""Config variants of the state VQVAE build the documented networks."""

import pytest

from configs import state_vqvae as configs
from learners.state_vqvae.learner import model_config


@pytest.mark.parametrize(
    "variant,blocks,hidden,bottleneck,codes,dim",
    [
        ("paper", 16, 256, 64, 64, 256),
        ("paper_main_text", 16, 256, 64, 128, 64),
        ("cpu_small", 6, 64, 32, 64, 64),
    ],
)
def test_variants(variant, blocks, hidden, bottleneck, codes, dim):
    c = configs.get_config(variant)
    m = model_config(c)
    assert (m.num_blocks, m.hidden, m.bottleneck) == (blocks, hidden, bottleneck)
    assert (m.vq.num_codebooks, m.vq.num_codes, m.vq.code_dim) == (2, codes, dim)
    assert c.optim.decay_rate == 0.9 and c.optim.decay_steps == 100_000


def test_unknown_variant():
    with pytest.raises(ValueError):
        configs.get_config("nope")
