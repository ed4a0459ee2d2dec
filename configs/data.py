"""Config of the chess data pipeline: Beam job, windows, Reverb table, iterators.

from configs import data
config = data.get_config()            # ml_collections.ConfigDict
config.replay.rate_limiter.kind = "sample_to_insert"
"""

from __future__ import annotations

import ml_collections

from configs.paths import REPO_ROOT, data_path

FIXTURE_GLOB = str(REPO_ROOT / "fixtures" / "chess" / "games.pgn")


def get_config() -> ml_collections.ConfigDict:
    config = ml_collections.ConfigDict()

    config.job = ml_collections.ConfigDict(
        {
            "inputs": [FIXTURE_GLOB],
            "output_dir": data_path("chess", "single"),  # under the data root
            "view": "single",  # single | two
            "min_elo": ml_collections.FieldReference(None, field_type=int),
            "min_date": ml_collections.FieldReference(None, field_type=str),
            "max_date": ml_collections.FieldReference(None, field_type=str),
            "min_plies": 2,
            "validation": "hash:0.05",  # hash:F | date:YYYY.MM.DD | glob:PATTERN | none
            "games_per_chunk": 500,
            "records_per_shard": 20_000,
            "beam_args": ["--direct_num_workers=2", "--direct_running_mode=multi_processing"],
        }
    )

    config.windows = ml_collections.ConfigDict(
        {
            "train_records": data_path("chess", "single", "train", "trajectories-*.tfrecord.gz"),
            "validation_records": data_path(
                "chess", "single", "validation", "trajectories-*.tfrecord.gz"
            ),
            "length": 10,  # agent steps per window (the paper's L)
            "num_codebooks": 0,  # > 0: windows carry the labelled codes (VQ paths)
            "shuffle_buffer": 1024,
            "seed": 0,
        }
    )

    config.replay = ml_collections.ConfigDict(
        {
            "table": "chess_windows",
            "max_size": 8_000,  # items (x windows_per_item windows, ~7 KB each)
            "sampler": "uniform",
            "priority_exponent": 1.0,
            "remover": "fifo",
            "max_times_sampled": 0,
            "rate_limiter": {
                "kind": "min_size",  # min_size | sample_to_insert | queue
                "min_size_to_sample": 500,  # items
                "samples_per_insert": 8.0,
                "error_buffer": 2_000.0,
            },
            "num_feeders": 2,
            "windows_per_item": 32,  # G windows per Reverb item (batch size % G == 0)
            # columns: Reverb-compressed (~3 KB per window); raw: uncompressed bytes
            # (~7-12 KB per window, cheaper sampling; pipeline.replay.item_format)
            "item_format": "columns",
            # Clients follow a restarted server (pipeline.replay.follow): a sampler
            # that waited this long for an item checks the registry and the server
            # and reconnects when it moved or is gone (earlier: every wait_log_s);
            # one on a live server with enough items gets a new sampler.
            "sample_timeout_s": 30.0,
            # While a learner waits (the table below its rate limiter's minimum, or a
            # lost server) it logs the table's item counts every this many seconds;
            # feeders check a server that does not confirm inserts as often.
            "wait_log_s": 10.0,
            # A feeder or learner that finds no replay server answering at the
            # registry's address (at the start or after losing its server) for this
            # long fails with an error naming its node and the address; a crashed
            # replay node that its launcher restarts answers again well within it.
            "connect_timeout_s": 300.0,
        }
    )

    config.batches = ml_collections.ConfigDict(
        # sampler_threads: Reverb samplers of a learner's iterator, each also expanding
        # its batches (about one per core the learner host can spare)
        {"batch_size": 256, "prefetch": 4, "sampler_threads": 2}
    )
    return config
