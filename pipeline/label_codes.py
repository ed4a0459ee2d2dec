"""Label trajectory TFRecords with a trained state VQVAE's codes (stage 1 -> stage 2).

Usage::

  python -m pipeline.label_codes --checkpoint pretrained/state_vqvae_cpu_small \\
      --records 'data/chess/single/train/trajectories-*.tfrecord.gz' [--records ...] \\
      --output_dir data/chess/single/labelled [--overwrite] [Beam pipeline options]

Writes ``DIR/{train,validation}/trajectories-*.tfrecord.gz`` (the input records
with ``codes`` added; the split of each record is kept) and ``DIR/labelling.json``.
Unknown flags are Beam pipeline options (``beam_jobs/README.md``); by default one
DirectRunner worker, since the encoder already uses every core.
"""

from __future__ import annotations

import argparse
import logging
import sys

import apache_beam as beam
from apache_beam.io.filesystems import FileSystems
from apache_beam.options.pipeline_options import PipelineOptions

from beam_jobs import code_labelling, schema
from learners.state_vqvae.encoding import CodeLabeller


def parse_args(argv: list[str]) -> tuple[argparse.Namespace, list[str]]:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--checkpoint", required=True, help="state VQVAE workdir or pretrained dir")
    parser.add_argument("--records", action="append", required=True, help="shard glob (repeat)")
    parser.add_argument("--output_dir", required=True)
    parser.add_argument("--batch_size", type=int, default=1024, help="transitions per encoder call")
    parser.add_argument("--records_per_batch", type=int, default=256)
    parser.add_argument("--records_per_shard", type=int, default=20_000)
    parser.add_argument("--overwrite", action="store_true", help="replace existing output shards")
    return parser.parse_known_args(argv)


def check_output(output_dir: str, overwrite: bool) -> None:
    existing = [
        m.path
        for split in schema.SPLITS
        for m in FileSystems.match([schema.shard_pattern(output_dir, split)])[0].metadata_list
    ]
    if existing and not overwrite:
        raise FileExistsError(
            f"--output_dir {output_dir} already holds {len(existing)} shards; pass --overwrite"
        )


def run(argv: list[str] | None = None) -> None:
    args, beam_args = parse_args(sys.argv[1:] if argv is None else argv)
    check_output(args.output_dir, args.overwrite)
    code_labelling.match_record_paths(args.records)  # fail early, naming the glob
    labeller = CodeLabeller(args.checkpoint, args.batch_size)
    labeller.load()  # fail early on a bad checkpoint; workers load their own copy
    logging.info("labelling with %s (%d codebooks)", labeller.source, labeller.num_codebooks)
    if not any(a.startswith("--direct_num_workers") for a in beam_args):
        beam_args = [*beam_args, "--direct_num_workers=1"]
    with beam.Pipeline(options=PipelineOptions(beam_args)) as pipeline:
        code_labelling.build_pipeline(
            pipeline,
            args.records,
            args.output_dir,
            CodeLabeller(args.checkpoint, args.batch_size),
            labeller.source,
            args.records_per_batch,
            args.records_per_shard,
        )
    print(f"labelled records in {args.output_dir} (labelling.json)", flush=True)


if __name__ == "__main__":
    logging.getLogger().setLevel(logging.INFO)
    run()
