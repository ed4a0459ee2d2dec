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


def labelled_by(output_dir: str) -> str | None:
    """The labeller (``PATH@STEP``) of ``output_dir/labelling.json``, or None."""
    from pipeline.steps import read_json

    info = read_json(f"{output_dir}/labelling.json")
    return info.get("labeller") if isinstance(info, dict) else None


def label(
    checkpoint: str,
    records: list[str],
    output_dir: str,
    *,
    overwrite: bool = False,
    batch_size: int = 1024,
    records_per_batch: int = 256,
    records_per_shard: int = 20_000,
    beam_args: list[str] | tuple[str, ...] = (),
) -> str:
    """Labels the records of the globs ``records`` with the state VQVAE at
    ``checkpoint`` into ``output_dir``; returns the labeller (``PATH@STEP``)."""
    check_output(output_dir, overwrite)
    code_labelling.match_record_paths(records)  # fail early, naming the glob
    labeller = CodeLabeller(checkpoint, batch_size)
    labeller.load()  # fail early on a bad checkpoint; workers load their own copy
    logging.info("labelling with %s (%d codebooks)", labeller.source, labeller.num_codebooks)
    beam_args = list(beam_args)
    if not any(a.startswith("--direct_num_workers") for a in beam_args):
        beam_args.append("--direct_num_workers=1")
    with beam.Pipeline(options=PipelineOptions(beam_args)) as pipeline:
        code_labelling.build_pipeline(
            pipeline,
            records,
            output_dir,
            CodeLabeller(checkpoint, batch_size),
            labeller.source,
            records_per_batch,
            records_per_shard,
        )
    return labeller.source


def run(argv: list[str] | None = None) -> None:
    args, beam_args = parse_args(sys.argv[1:] if argv is None else argv)
    label(
        args.checkpoint,
        args.records,
        args.output_dir,
        overwrite=args.overwrite,
        batch_size=args.batch_size,
        records_per_batch=args.records_per_batch,
        records_per_shard=args.records_per_shard,
        beam_args=beam_args,
    )
    print(f"labelled records in {args.output_dir} (labelling.json)", flush=True)


if __name__ == "__main__":
    logging.getLogger().setLevel(logging.INFO)
    run()
