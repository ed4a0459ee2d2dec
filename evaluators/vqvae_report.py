"""Report on a trained state VQVAE: reconstruction quality and code health.

    python -m evaluators.vqvae_report --checkpoint C --records GLOB --out DIR
    python -m evaluators.vqvae_report --checkpoint C --pgn GLOB --out DIR

``C`` is a learner workdir or a pretrained folder (``config.json`` plus
``checkpoints/``), or an Orbax ``checkpoints`` folder whose parent has
``config.json``. Transitions come from single-view trajectory TFRecords
(``--records``) or are built from PGN (``--pgn``).

Writes ``DIR/report.json`` and plots (``per_square_accuracy.png``,
``code_usage.png``). Metrics (means over transitions):

* ``square_accuracy`` / ``per_square_accuracy`` [8x8, mover's frame, rank 0 at
  the bottom]; ``field_accuracy`` per non-square field;
* ``exact_match``: the decoded s_{t+1} equals the true one on every square and
  (clipped) field; ``board_match``: all 64 squares equal;
* per codebook: ``perplexity`` and ``usage`` (fraction of codes used at least once
  on the evaluated transitions), and the number of distinct code tuples;
* reply metrics on ``--reply-samples`` transitions: s_t and a_t are replayed with
  python-chess and every legal opponent reply is enumerated.
  ``reply_determined``: the decoded board (squares) equals the board after the
  true reply, i.e. the code pinned down the opponent's move;
  ``decoded_is_legal_reply``: it equals the board after *some* legal reply.
* factorised models (config ``agent_vq``) also get ``action_accuracy`` (the
  action decoder's arg-max from s_t and the agent code equals a_t) and
  ``agent_codebooks`` (perplexity/usage/counts per agent codebook).
"""

from __future__ import annotations

import argparse
import json
import os

import jax
import jax.numpy as jnp
import numpy as np

from envs.chess import actions as chess_actions
from envs.chess import observation as chess_obs
from learners.state_vqvae import data as data_lib
from learners.state_vqvae.encoding import resolve_checkpoint
from learners.state_vqvae.learner import restore_state
from networks import chess_state as cs
from networks.vector_quantizer import VQ_STATE
from runstore.checkpoints import write_json


def _predict(learner, state, transitions, batch_size):
    """Decoded observations int32 [N, 72], env codes int32 [N, M_e] and, for a
    factorised model, agent codes int32 [N, M_a] and predicted actions int32 [N]
    (else None, None)."""
    factorised = learner.network.config.factorised

    @jax.jit
    def fwd(batch):
        out = learner.network.apply(
            {"params": state.params, VQ_STATE: state.vq_state},
            batch["obs"],
            batch["action"],
            batch["next_obs"],
            train=False,
        )
        decoded = cs.assemble_observation(out.square_logits, out.field_logits)
        if not factorised:
            return decoded, out.vq.indices
        actions = jnp.argmax(out.action_logits, -1).astype(jnp.int32)
        return decoded, out.vq.indices, out.agent_vq.indices, actions

    parts = []
    n = len(transitions)
    for batch in data_lib.sequential_batches(transitions, batch_size):
        b = {k: jnp.asarray(batch[k]) for k in data_lib.BATCH_KEYS}
        parts.append(jax.device_get(fwd(b)))
    out = [np.concatenate(p)[:n] for p in zip(*parts, strict=True)]
    return tuple(out) if factorised else (out[0], out[1], None, None)


def _codebook_stats(codes: np.ndarray, num_codes: int) -> list[dict]:
    stats = []
    for m in range(codes.shape[1]):
        counts = np.bincount(codes[:, m], minlength=num_codes)
        p = counts / counts.sum()
        ent = -np.sum(p[p > 0] * np.log(p[p > 0]))
        stats.append(
            {
                "perplexity": float(np.exp(ent)),
                "usage": float(np.mean(counts > 0)),
                "counts": counts.tolist(),
            }
        )
    return stats


def reply_metrics(transitions, decoded: np.ndarray, num: int, seed: int = 0) -> dict:
    """Replays s_t + a_t and matches the decoded squares against all legal replies."""
    rng = np.random.default_rng(seed)
    n = len(transitions)
    idx = rng.choice(n, size=min(num, n), replace=False)
    determined = legal = 0
    for i in idx:
        board = chess_obs.decode_board(transitions.obs[i].astype(np.int32))
        board.push(chess_actions.decode_move(board, int(transitions.action[i])))
        true_sq = transitions.next_obs[i, :64]
        dec_sq = decoded[i, :64]
        match_true = match_any = False
        for reply in list(board.legal_moves):
            board.push(reply)
            sq = chess_obs.encode_observation(board, repetitions=0)[:64]
            board.pop()
            if np.array_equal(sq, dec_sq):
                match_any = True
                if np.array_equal(sq, true_sq):
                    match_true = True
        determined += match_true
        legal += match_any
    k = max(len(idx), 1)
    return {
        "reply_samples": int(len(idx)),
        "reply_determined": determined / k,
        "decoded_is_legal_reply": legal / k,
    }


def compute_report(learner, state, transitions, batch_size=1024, reply_samples=5000) -> dict:
    config = learner.config
    decoded, codes, agent_codes, pred_actions = _predict(learner, state, transitions, batch_size)
    true = transitions.next_obs.astype(np.int32)
    true_fields = np.asarray(cs.field_targets(jnp.asarray(true)))
    dec_fields = decoded[:, [s.index for s in cs.FIELD_SPECS]]
    sq_ok = decoded[:, :64] == true[:, :64]
    fl_ok = dec_fields == true_fields
    report = {
        "num_transitions": int(len(transitions)),
        "square_accuracy": float(sq_ok.mean()),
        "per_square_accuracy": sq_ok.mean(0).reshape(8, 8).tolist(),
        "field_accuracy": {s.name: float(fl_ok[:, i].mean()) for i, s in enumerate(cs.FIELD_SPECS)},
        "board_match": float(sq_ok.all(1).mean()),
        "exact_match": float((sq_ok.all(1) & fl_ok.all(1)).mean()),
        "codebooks": _codebook_stats(codes, config.vq.num_codes),
        "distinct_codes": int(len({tuple(c) for c in codes.tolist()})),
    }
    if agent_codes is not None:
        report["action_accuracy"] = float(np.mean(pred_actions == transitions.action))
        report["agent_codebooks"] = _codebook_stats(agent_codes, config.agent_vq.num_codes)
    if reply_samples:
        report.update(reply_metrics(transitions, decoded, reply_samples))
    return report


def write_plots(report: dict, out_dir: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    acc = np.asarray(report["per_square_accuracy"])
    fig, ax = plt.subplots(figsize=(5, 4.5))
    im = ax.imshow(acc, origin="lower", cmap="viridis", vmin=min(acc.min(), 0.99), vmax=1.0)
    ax.set_xticks(range(8), list("abcdefgh"))
    ax.set_yticks(range(8), [str(r + 1) for r in range(8)])
    for r in range(8):
        for f in range(8):
            ax.text(f, r, f"{acc[r, f] * 100:.2f}", ha="center", va="center", fontsize=6, color="w")
    ax.set_title(f"per-square accuracy (mover's frame), exact {report['exact_match']:.4f}")
    fig.colorbar(im, ax=ax)
    fig.tight_layout()
    fig.savefig(os.path.join(out_dir, "per_square_accuracy.png"), dpi=120)
    plt.close(fig)

    books = report["codebooks"]
    fig, axes = plt.subplots(1, len(books), figsize=(5 * len(books), 3), squeeze=False)
    for i, (ax, cb) in enumerate(zip(axes[0], books, strict=True)):
        counts = np.asarray(cb["counts"])
        ax.bar(np.arange(len(counts)), counts / max(counts.sum(), 1))
        ax.set_title(f"codebook {i}: perplexity {cb['perplexity']:.1f}, usage {cb['usage']:.2f}")
        ax.set_xlabel("code")
        ax.set_ylabel("frequency")
    fig.tight_layout()
    fig.savefig(os.path.join(out_dir, "code_usage.png"), dpi=120)
    plt.close(fig)


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--checkpoint", required=True)
    p.add_argument("--records", help="glob of single-view trajectory TFRecords")
    p.add_argument("--pgn", help="glob of PGN files (.pgn / .pgn.xz)")
    p.add_argument("--out", required=True)
    p.add_argument("--max-games", type=int, default=1000, help="PGN games / trajectories read")
    p.add_argument("--max-transitions", type=int, default=0, help="0: all")
    p.add_argument("--reply-samples", type=int, default=5000)
    p.add_argument("--batch-size", type=int, default=1024)
    p.add_argument("--step", type=int, default=None, help="checkpoint step (default latest)")
    args = p.parse_args(argv)
    if bool(args.records) == bool(args.pgn):
        p.error("give exactly one of --records or --pgn")
    config, ckpt_dir = resolve_checkpoint(args.checkpoint)
    learner, state = restore_state(config, ckpt_dir, args.step)
    if args.records:
        transitions = data_lib.records_transitions(args.records, args.max_games or None)
        source = {"records": args.records}
    else:
        transitions = data_lib.read_pgn_transitions(args.pgn, args.max_games or None)
        source = {"pgn": args.pgn}
    if args.max_transitions:
        transitions = transitions.slice(args.max_transitions)
    report = compute_report(learner, state, transitions, args.batch_size, args.reply_samples)
    report.update(
        source=source,
        max_games=args.max_games,
        checkpoint=os.path.abspath(args.checkpoint),
        step=int(state.step),
        variant=config.variant,
    )
    os.makedirs(args.out, exist_ok=True)
    write_json(os.path.join(args.out, "report.json"), report)
    write_plots(report, args.out)
    summary = {k: report[k] for k in ("exact_match", "board_match", "square_accuracy")}
    summary["usage"] = [cb["usage"] for cb in report["codebooks"]]
    summary["perplexity"] = [round(cb["perplexity"], 2) for cb in report["codebooks"]]
    for k in ("reply_determined", "decoded_is_legal_reply"):
        if k in report:
            summary[k] = report[k]
    print(json.dumps(summary, indent=1))
    return report


if __name__ == "__main__":
    main()
