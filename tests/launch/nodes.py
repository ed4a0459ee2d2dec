"""Small node functions for launcher tests (importable by spawned processes)."""

from __future__ import annotations

import json
import os
import time


def _append(path: str, record: dict) -> None:
    with open(path, "a") as f:
        f.write(json.dumps(record) + "\n")


def heartbeat_service(ctx, out: str, period_s: float = 0.05) -> None:
    """A feeder-like service: publishes its address, beats until stopped."""
    _append(out, {"event": "start", "attempt": ctx.attempt, "pid": os.getpid()})
    ctx.publish(f"address.{ctx.name}", f"localhost:{os.getpid()}")
    while not ctx.sleep(period_s):
        pass
    _append(out, {"event": "stop", "pid": os.getpid()})


def checkpointed_job(
    ctx, out: str, steps: int, step_s: float = 0.05, needs: str | None = None
) -> None:
    """A learner-like job: resumes from its checkpoint file, one line per step."""
    if needs:
        ctx.lookup(needs, timeout_s=60)
    ckpt = out + ".ckpt"
    step = 0
    if os.path.exists(ckpt):
        with open(ckpt) as f:
            step = int(f.read())
    _append(out, {"event": "resume", "from": step, "attempt": ctx.attempt, "pid": os.getpid()})
    while step < steps:
        time.sleep(step_s)
        step += 1
        _append(out, {"event": "step", "step": step})
        tmp = ckpt + ".tmp"
        with open(tmp, "w") as f:
            f.write(str(step))
        os.replace(tmp, ckpt)


def failing_job(ctx) -> None:
    raise RuntimeError("this node always fails")
