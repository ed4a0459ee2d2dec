"""The validation reduction shared by the learners: weighted means over batches."""

from __future__ import annotations

from collections.abc import Callable, Iterable
from typing import Any

import jax


def weighted_means(
    step_fn: Callable[[Any, Any], tuple[Any, Any, Any]],
    state: Any,
    batches: Iterable[Any],
    prepare: Callable[[Any], Any],
    count_key: str | None = "num_samples",
    empty_error: str | None = None,
) -> tuple[dict[str, float], Any]:
    """Weighted means of ``step_fn(state, prepare(batch)) -> (metrics, weight, extra)``
    over ``batches`` (metrics: scalars; weight: rows or 1 per batch; extra: a pytree
    summed over batches, e.g. code counts [M, K], or None).

    Returns (``{metric: sum(v * w) / max(sum(w), 1)}`` plus ``count_key: sum(w)``
    when given, the summed extra or None). ``empty_error``: ValueError with this
    message when the batches weigh nothing.
    """
    totals: dict[str, float] = {}
    n, extra = 0.0, None
    for batch in batches:
        metrics, weight, more = jax.device_get(step_fn(state, prepare(batch)))
        for k, v in metrics.items():
            totals[k] = totals.get(k, 0.0) + float(v) * float(weight)
        n += float(weight)
        if more is not None:
            extra = (
                more if extra is None else jax.tree_util.tree_map(lambda a, b: a + b, extra, more)
            )
    if empty_error is not None and n == 0:
        raise ValueError(empty_error)
    out = {k: v / max(n, 1.0) for k, v in totals.items()}
    if count_key:
        out[count_key] = n
    return out, extra
