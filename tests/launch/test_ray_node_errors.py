"""On Ray, a node that raises is restarted like a crashed one (as on the local launcher)."""

from __future__ import annotations

import json

import pytest

from pipeline.program import NodeSpec, Program


@pytest.mark.slow
def test_ray_restarts_a_node_that_raises_and_names_the_last_error(tmp_path):
    ray = pytest.importorskip("ray")
    from pipeline.launchers.ray_launcher import RayLauncher

    out = tmp_path / "once.jsonl"
    once = Program(
        "once",
        (NodeSpec("job", "tests.launch.nodes:fails_once", {"out": str(out)}),),
        str(tmp_path),
    )
    always = Program(
        "always",
        (NodeSpec("bad", "tests.launch.nodes:failing_job", max_restarts=1),),
        str(tmp_path),
    )
    try:
        status = RayLauncher(once, num_cpus=2, poll_s=0.1).run()
        with pytest.raises(RuntimeError, match="bad failed after its restarts.*always fails"):
            RayLauncher(always, num_cpus=2, poll_s=0.1).run()
    finally:
        ray.shutdown()
    assert status["job"]["status"] == "done"
    starts = [json.loads(line) for line in out.read_text().splitlines()]
    assert [s["attempt"] for s in starts] == [0, 1] and starts[0]["pid"] != starts[1]["pid"]
