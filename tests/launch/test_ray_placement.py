"""Ray placement of program nodes: resources a node needs or prefers, from specs and configs."""

from __future__ import annotations

import pytest

from configs import pipeline as pipeline_configs
from pipeline.launchers.ray_placement import Placer
from pipeline.program import NodeSpec
from pipeline.stages import build_program


def test_node_spec_rejects_bad_resources():
    with pytest.raises(ValueError, match=r"node 'a': resources names 'CPU'"):
        NodeSpec("a", "m:f", resources={"CPU": 1})
    with pytest.raises(ValueError, match=r"node 'a': prefer_resources\['gpu_host'\] = 0"):
        NodeSpec("a", "m:f", prefer_resources={"gpu_host": 0})


def test_placer_prefers_live_nodes_offering_the_resources_and_spreads_over_them():
    dead, head, w1, w2 = (f"{i:02x}" * 28 for i in range(1, 5))  # Ray node ids: 28 bytes hex
    nodes = [
        {"NodeID": dead, "Alive": False, "Resources": {"worker_node": 1.0}},
        {"NodeID": head, "Alive": True, "Resources": {"CPU": 2.0}},
        {"NodeID": w2, "Alive": True, "Resources": {"worker_node": 2.0}},
        {"NodeID": w1, "Alive": True, "Resources": {"worker_node": 1.0}},
    ]
    placer = Placer()
    spec = NodeSpec("learner", "m:f", prefer_resources={"worker_node": 1})
    chosen = [placer.options(spec, nodes)["scheduling_strategy"] for _ in range(3)]
    assert [s.node_id for s in chosen] == [w1, w2, w1]
    assert all(s.soft for s in chosen)
    assert "resources" not in placer.options(spec, nodes)  # preferred, not demanded
    wanted = NodeSpec("learner", "m:f", prefer_resources={"worker_node": 2})
    assert placer.options(wanted, nodes)["scheduling_strategy"].node_id == w2
    missing = NodeSpec("learner", "m:f", prefer_resources={"tpu_host": 1})
    assert "scheduling_strategy" not in placer.options(missing, nodes)
    pinned = NodeSpec("replay", "m:f", resources={"head_node": 0.5})
    assert placer.options(pinned, nodes) == {"resources": {"head_node": 0.5}}


def test_pipeline_config_places_nodes_by_name(tmp_path):
    config = pipeline_configs.get_config("cpu_small")
    config.workdir = str(tmp_path)
    config.placement = {
        "transition_learner": {"prefer_resources": {"gpu_host": 1}},
        "transition_replay": {"resources": {"head_node": 1}},
        "state_vqvae_learner": {"resources": {"gpu_host": 1}},  # a stage not run here
    }
    program = build_program(config, ("transition",))
    assert program.node("transition_learner").prefer_resources == {"gpu_host": 1}
    assert program.node("transition_replay").resources == {"head_node": 1}
    assert program.node("transition_feeder_0").resources == {}
    config.placement = {"transition_lerner": {"resources": {"gpu_host": 1}}}
    with pytest.raises(
        ValueError, match=r"placement names unknown node\(s\) \['transition_lerner'\]"
    ):
        build_program(config, ("transition",))
    config.placement = {"transition_learner": {"num_gpus": 1}}
    with pytest.raises(
        ValueError, match=r"placement.transition_learner: unknown key\(s\) \['num_gpus'\]"
    ):
        build_program(config, ("transition",))
    config.placement = {"transition_learner": {"resources": {"GPU": 1}}}
    with pytest.raises(ValueError, match="node 'transition_learner': resources names 'GPU'"):
        build_program(config, ("transition",))
