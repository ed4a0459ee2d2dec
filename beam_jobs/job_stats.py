"""Job statistics: a Beam CombineFn over per-game summaries, and its outputs.

``stats.json`` keys: games_read, games_kept, games_skipped, skipped (reason ->
count), skipped_examples (first ``MAX_EXAMPLES`` skips by location, sorted),
positions, trajectories, splits (split -> games / trajectories / positions),
plies_per_game (mean, min, quantiles, max), elo (quantiles over all player
ratings of kept games, and the number of ratings present / missing). The PNG
is a histogram of those player ratings.
"""

from __future__ import annotations

import collections
import json

import apache_beam as beam

from beam_jobs.game_processing import Kept, Skipped

MAX_EXAMPLES = 200
QUANTILES = (0.01, 0.05, 0.25, 0.5, 0.75, 0.95, 0.99)


def _new():
    return {
        "read": 0,
        "skipped": collections.Counter(),
        "examples": [],
        "splits": {},
        "plies": collections.Counter(),
        "elo": collections.Counter(),
        "elo_missing": 0,
    }


class StatsFn(beam.CombineFn):
    """Combines Kept / Skipped summaries into one accumulator dict."""

    def create_accumulator(self):
        return _new()

    def add_input(self, acc, summary):
        acc["read"] += 1
        if isinstance(summary, Skipped):
            acc["skipped"][summary.reason] += 1
            if len(acc["examples"]) < MAX_EXAMPLES:
                acc["examples"].append(
                    (summary.source, summary.offset, summary.reason, summary.detail)
                )
            return acc
        assert isinstance(summary, Kept)
        entry = acc["splits"].setdefault(summary.split, [0, 0, 0])
        entry[0] += 1
        entry[1] += summary.trajectories
        entry[2] += summary.positions
        acc["plies"][summary.plies] += 1
        for elo in (summary.white_elo, summary.black_elo):
            if elo >= 0:
                acc["elo"][elo] += 1
            else:
                acc["elo_missing"] += 1
        return acc

    def merge_accumulators(self, accumulators):
        out = _new()
        for acc in accumulators:
            out["read"] += acc["read"]
            out["skipped"].update(acc["skipped"])
            out["examples"].extend(acc["examples"])
            for split, entry in acc["splits"].items():
                target = out["splits"].setdefault(split, [0, 0, 0])
                for i in range(3):
                    target[i] += entry[i]
            out["plies"].update(acc["plies"])
            out["elo"].update(acc["elo"])
            out["elo_missing"] += acc["elo_missing"]
        out["examples"] = sorted(out["examples"])[:MAX_EXAMPLES]
        return out

    def extract_output(self, acc):
        return summarize(acc)


def _quantiles(counter: collections.Counter) -> dict:
    total = sum(counter.values())
    if not total:
        return {}
    values = sorted(counter)
    out = {"min": values[0], "max": values[-1]}
    out["mean"] = round(sum(v * c for v, c in counter.items()) / total, 3)
    targets = list(QUANTILES)
    seen = 0
    for v in values:
        seen += counter[v]
        while targets and seen >= targets[0] * total:
            out[f"p{round(targets.pop(0) * 100)}"] = v
    return out


def summarize(acc) -> dict:
    """JSON-ready statistics from a combined accumulator."""
    kept = sum(e[0] for e in acc["splits"].values())
    return {
        "games_read": acc["read"],
        "games_kept": kept,
        "games_skipped": sum(acc["skipped"].values()),
        "skipped": dict(sorted(acc["skipped"].items())),
        "skipped_examples": [
            {"source": s, "offset": o, "reason": r, "detail": d}
            for s, o, r, d in sorted(acc["examples"])
        ],
        "positions": sum(e[2] for e in acc["splits"].values()),
        "trajectories": sum(e[1] for e in acc["splits"].values()),
        "splits": {
            split: {"games": e[0], "trajectories": e[1], "positions": e[2]}
            for split, e in sorted(acc["splits"].items())
        },
        "plies_per_game": _quantiles(acc["plies"]),
        "elo": {
            **_quantiles(acc["elo"]),
            "ratings_present": sum(acc["elo"].values()),
            "ratings_missing": acc["elo_missing"],
        },
        "elo_counts": {str(k): v for k, v in sorted(acc["elo"].items())},
    }


def write_outputs(stats: dict, output_dir: str, extra: dict | None = None) -> None:
    """Writes ``stats.json`` and ``elo_histogram.png`` under ``output_dir``."""
    import io

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from apache_beam.io.filesystems import FileSystems

    stats = {**stats, **(extra or {})}
    with FileSystems.create(f"{output_dir}/stats.json") as f:
        f.write(json.dumps(stats, indent=1).encode("utf-8"))
    counts = {int(k): v for k, v in stats["elo_counts"].items()}
    fig, ax = plt.subplots(figsize=(6, 3.5))
    if counts:
        ax.hist(list(counts), bins=60, weights=list(counts.values()))
    ax.set_xlabel("player rating (Elo)")
    ax.set_ylabel("players x games")
    ax.set_title(f"Ratings in kept games ({stats['games_kept']} games)")
    fig.tight_layout()
    png = io.BytesIO()
    fig.savefig(png, format="png", dpi=110)
    plt.close(fig)
    with FileSystems.create(f"{output_dir}/elo_histogram.png") as f:
        f.write(png.getvalue())
