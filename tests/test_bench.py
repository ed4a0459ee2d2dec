"""The benchmark harnesses (``bench/``): every CLI answers ``--help``, the cheap
headlines run at a tiny size and print their machine and mode lines."""

from __future__ import annotations

import importlib
import os

import pytest

from bench import __main__ as bench_main
from bench import machine

AREAS = bench_main.AREAS
BENCH = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "bench")


@pytest.mark.parametrize("area", AREAS)
def test_every_subcommand_answers_help(area, capsys):
    module = importlib.import_module(f"bench.{area}")
    with pytest.raises(SystemExit) as e:
        module.main(["--help"])
    assert e.value.code == 0
    assert "headline" in capsys.readouterr().out
    for name in module.COMMANDS:
        with pytest.raises(SystemExit) as e:
            module.main([name, "--help"])
        assert e.value.code == 0, name
        assert f"{name}" in capsys.readouterr().out


def test_no_harness_edits_sys_path():
    for name in os.listdir(BENCH):
        if name.endswith(".py"):
            with open(os.path.join(BENCH, name)) as f:
                text = f.read()
            assert "sys.path.insert" not in text and "sys.path.append" not in text, name


def test_unknown_area_is_refused(capsys):
    with pytest.raises(SystemExit):
        bench_main.main(["nope"])
    assert "unknown area" in capsys.readouterr().err


def test_encoding_headline_prints_machine_and_mode(capsys):
    from bench import encoding

    row = encoding.main(["mask", "--positions", "200", "--repeats", "1"])
    out = capsys.readouterr().out
    assert out.startswith("machine: ") and "\nmode: encoding mask 200 positions" in out
    assert row["bare list(legal_moves) vs bare"] == 1.0 and row["legal_mask"] > 0


def test_data_bare_on_the_fixture_games(capsys):
    from bench import data

    row = data.main(["bare", "--input", data.FIXTURE])
    out = capsys.readouterr().out
    assert out.startswith("machine: ") and "mode: data bare" in out
    assert row["games"] == 240 and row["positions"] > 10_000


def test_first_games_cuts_a_pgn(tmp_path):
    from bench import data

    dst = str(tmp_path / "three.pgn")
    assert data.first_games(data.FIXTURE, 3, dst) == 3
    assert data.run_bare([dst])["games"] == 3


def test_machine_line_names_cores_and_load():
    line = machine.describe()
    assert f"{os.cpu_count()} cores" in line and "load1" in line


def test_maze_track_reads_the_stage_times_of_the_driver():
    from bench import maze

    assert maze._DONE.match("[3/5] frame: done in 46.0 s").groups() == ("frame", "46.0")
    assert maze._DONE.match("[3/5] frame: running, log /w/logs/frame.log") is None
    assert maze._DONE.match("[3/5] frame: frame VQVAE (log /w/logs/frame.log) ...") is None
    assert maze._DONE.match("[2/5] dataset: 4 train / 2 test in 3.5 s").group(2) == "3.5"
    line = "maze_track: stages collect,dataset complete in 270.0 s"
    assert maze._TOTAL.search(line).group(1) == "270.0"


def test_cli_keeps_an_option_named_run():
    commands = {"x": (lambda p: p.add_argument("--run", default="r"), lambda a: a.run)}
    assert machine.cli("prog", "doc", commands, "x", ["x", "--run", "dir"]) == "dir"
    assert machine.cli("prog", "doc", commands, "x", []) == "r"
