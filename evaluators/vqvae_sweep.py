"""Reconstruction quality of the state VQVAE against the number of codes.

    python -m evaluators.vqvae_sweep --config configs/state_vqvae.py:cpu_small \
        --codes 8 16 32 64 128 --steps 1500 --workdir DIR --out OUT \
        [--valid-pgn GLOB] [--max-games 300] [--reply-samples 1000] [--set key=value ...]

For every K in ``--codes`` the same config with ``vq.num_codes = K`` (every
codebook; ``--set`` overrides other fields) is trained for ``--steps`` steps in
``DIR/codes_K`` (resumable: a rerun trains only what is missing, a finished run
is not touched) and reported with ``evaluators.vqvae_report.compute_report`` on
the validation games (``--valid-pgn``, default the config's ``data.valid_pgn``).
Training data are parsed once and shared by every K.

Writes ``OUT/codes_K/report.json`` (+ the report's plots), ``OUT/sweep.json``
(``rows``: one per K with ``num_codes``, ``step``, ``exact_match``,
``board_match``, ``square_accuracy``, ``reply_determined``,
``decoded_is_legal_reply``, ``perplexity`` / ``usage`` per codebook and the
number of distinct code tuples) and ``OUT/sweep.png`` (those metrics against
log2 K). The paper's point: too few codes cannot name the opponent's reply
(tens of legal replies), more codes make that possible at some cost in
training speed and codebook usage.
"""

from __future__ import annotations

import argparse
import json
import os

import ml_collections

from configs.loading import apply_overrides, load_config

ROW_METRICS = (
    "exact_match",
    "board_match",
    "square_accuracy",
    "reply_determined",
    "decoded_is_legal_reply",
)


def check_codes(codes: list[int]) -> list[int]:
    if not codes:
        raise ValueError("--codes: give at least one number of codes")
    bad = [k for k in codes if k < 2]
    if bad:
        raise ValueError(f"--codes {bad}: every number of codes must be >= 2")
    if len(set(codes)) != len(codes):
        raise ValueError(f"--codes {codes}: repeated values")
    return sorted(codes)


def sweep_row(num_codes: int, report: dict) -> dict:
    """The sweep's summary of one ``compute_report`` result."""
    row = {"num_codes": num_codes, "step": report.get("step")}
    for k in ROW_METRICS:
        row[k] = report.get(k)
    row["perplexity"] = [cb["perplexity"] for cb in report["codebooks"]]
    row["usage"] = [cb["usage"] for cb in report["codebooks"]]
    row["distinct_code_tuples"] = report.get("distinct_codes")
    return row


def write_sweep_plot(rows: list[dict], path: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ks = [r["num_codes"] for r in rows]
    fig, (ax, bx) = plt.subplots(1, 2, figsize=(10, 4))
    for key in ROW_METRICS:
        values = [r[key] for r in rows]
        if all(v is not None for v in values):
            ax.plot(ks, values, marker="o", label=key)
    ax.set_xscale("log", base=2)
    ax.set_xticks(ks, [str(k) for k in ks])
    ax.set_xlabel("codes per codebook (K)")
    ax.set_ylabel("validation rate")
    ax.set_ylim(0, 1.02)
    ax.legend(fontsize=8)
    ax.set_title(f"reconstruction vs cardinality ({rows[0]['step']} steps each)")
    for m in range(len(rows[0]["perplexity"])):
        bx.plot(ks, [r["perplexity"][m] for r in rows], marker="o", label=f"perplexity {m}")
    bx.plot(ks, ks, ls="--", color="grey", label="K (uniform use)")
    bx.set_xscale("log", base=2)
    bx.set_yscale("log", base=2)
    bx.set_xticks(ks, [str(k) for k in ks])
    bx.set_xlabel("codes per codebook (K)")
    bx.set_ylabel("code perplexity")
    bx.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def run_sweep(
    config: ml_collections.ConfigDict,
    codes: list[int],
    steps: int,
    workdir: str,
    out: str,
    train,
    valid,
    reply_samples: int = 1000,
    log_fn=print,
) -> list[dict]:
    """Trains (or resumes) one model per K and reports each; returns the sweep rows.

    ``train`` / ``valid``: ``learners.state_vqvae.data.Transitions`` (training
    data and the transitions the reports are computed on).
    """
    from evaluators import vqvae_report
    from learners.state_vqvae import data as data_lib
    from learners.state_vqvae.learner import StateVQVAELearner

    rows = []
    for k in check_codes(list(codes)):
        c = ml_collections.ConfigDict(config.to_dict())
        c.vq.num_codes = k
        c.num_steps = steps
        run_dir = os.path.join(workdir, f"codes_{k}")
        log_fn(f"[sweep] K={k}: training to step {steps} in {run_dir}")
        learner = StateVQVAELearner(c)
        state = learner.train(  # a finished run is restored, not retrained
            lambda start, c=c: data_lib.random_batches(train, c.batch_size, c.seed, start),
            run_dir,
            log_fn=log_fn,
        )
        report = vqvae_report.compute_report(learner, state, valid, 1024, reply_samples)
        report.update(step=int(state.step), num_codes=k, checkpoint=os.path.abspath(run_dir))
        report_dir = os.path.join(out, f"codes_{k}")
        os.makedirs(report_dir, exist_ok=True)
        vqvae_report.write_json(os.path.join(report_dir, "report.json"), report)
        vqvae_report.write_plots(report, report_dir)
        rows.append(sweep_row(k, report))
        log_fn(f"[sweep] {json.dumps(rows[-1])}")
    summary = {
        "variant": config.variant,
        "steps": steps,
        "batch_size": config.batch_size,
        "num_codebooks": len(rows[0]["perplexity"]),
        "valid_transitions": len(valid),
        "rows": rows,
    }
    os.makedirs(out, exist_ok=True)
    vqvae_report.write_json(os.path.join(out, "sweep.json"), summary)
    write_sweep_plot(rows, os.path.join(out, "sweep.png"))
    return rows


def main(argv=None) -> list[dict]:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--config", required=True, help="configs/state_vqvae.py:<variant>")
    p.add_argument("--codes", type=int, nargs="+", default=[8, 16, 32, 64, 128])
    p.add_argument("--steps", type=int, required=True, help="training steps per K")
    p.add_argument("--workdir", required=True, help="one run folder per K under it")
    p.add_argument("--out", required=True)
    p.add_argument("--valid-pgn", default=None, help="default: the config's data.valid_pgn")
    p.add_argument("--max-games", type=int, default=300, help="validation games read")
    p.add_argument("--reply-samples", type=int, default=1000)
    p.add_argument("--set", action="append", default=[], help="config override key=value")
    args = p.parse_args(argv)
    if args.steps < 1:
        p.error(f"--steps {args.steps}: must be >= 1")
    try:
        codes = check_codes(args.codes)
        config = load_config(args.config)
        apply_overrides(config, args.set)
    except (ValueError, FileNotFoundError) as e:
        p.error(str(e))
    if config.data.source != "pgn":
        p.error(f"data.source={config.data.source!r}: the sweep reads PGN (data.source='pgn')")

    from learners.state_vqvae import data as data_lib

    train, valid = data_lib.load_pgn_data(config)
    if args.valid_pgn:
        valid = data_lib.read_pgn_transitions(args.valid_pgn, args.max_games or None)
    print(f"[sweep] train transitions {len(train)}, report transitions {len(valid)}", flush=True)
    return run_sweep(
        config,
        codes,
        args.steps,
        args.workdir,
        args.out,
        train,
        valid,
        args.reply_samples,
        log_fn=lambda m: print(m, flush=True),
    )


if __name__ == "__main__":
    main()
