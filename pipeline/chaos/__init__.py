"""Chaos runs: a program stage under SIGKILLs of randomly chosen nodes.

    python -m pipeline.chaos --config configs/pipeline.py:cpu_small --stage transition \
        --kills 10 --seed 0 [--launcher ray] [--set KEY=VALUE ...] [--out DIR]

* ``observers``: each node's kind and how to read its progress;
* ``progress``: the learners' step history during the run;
* ``killer``: the kills, one at a time, each followed by the wait for recovery;
* ``runner``: the run and its checks (stage finished, learner steps, final
  checkpoint, evaluator games, replay recovery time), ``OUT/summary.json``.
"""
