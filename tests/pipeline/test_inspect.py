import json

from beam_jobs import schema
from pipeline import inspect

KEYS = {"game_id", "view", "color", "fens", "actions", "rewards", "value_targets", "meta"}


def test_inspect_prints_one_json_object_per_trajectory(single_dataset, capsys):
    out, _ = single_dataset
    inspect.main(["--records", schema.shard_pattern(str(out), "train"), "--limit", "3"])
    lines = capsys.readouterr().out.strip().splitlines()
    assert len(lines) == 3
    for line in lines:
        row = json.loads(line)
        assert KEYS <= set(row)
        assert row["view"] == "single" and row["color"] in ("white", "black")
        assert (
            len(row["fens"])
            == len(row["actions"])
            == len(row["rewards"])
            == len(row["value_targets"])
        )
        for key in ("source", "offset", "white_elo", "black_elo", "date", "result", "termination"):
            assert key in row["meta"]
