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


# ------------------------------------------------ a tiny program for SIGTERM and chaos runs


def _alive(pid: int) -> bool:
    from pipeline.chaos.killer import alive

    return alive(pid)


def table_service(ctx, restore_s: float = 0.3, client_timeout_s: float = 0.5) -> None:
    """A replay-server-like service: restores its "table" (``restore_s``), then
    publishes ``address.NAME`` and ``NAME.restored`` as ``replay_server_node`` does.
    ``client_timeout_s`` is what its clients (``client_job``) wait on a lost server."""
    began = time.time()
    if ctx.sleep(restore_s):
        return
    ctx.publish(f"address.{ctx.name}", f"localhost:{os.getpid()}")
    ctx.publish(
        f"{ctx.name}.restored", {"size": 0, "restore_s": time.time() - began, "time": time.time()}
    )
    while not ctx.sleep(0.05):
        pass


def client_job(
    ctx, out: str, steps: int, replay: str, step_s: float = 0.05, client_timeout_s: float = 0.5
) -> None:
    """A learner-like job that needs its replay server: ``checkpointed_job`` whose
    steps wait while the server (``table_service`` ``replay``) is down; a lost
    server is looked up again after ``client_timeout_s``. Lines carry ``t`` (time)."""
    ckpt = out + ".ckpt"
    step = 0
    if os.path.exists(ckpt):
        with open(ckpt) as f:
            step = int(f.read())
    _append(out, {"event": "resume", "from": step, "attempt": ctx.attempt, "pid": os.getpid()})
    key = f"address.{replay}"
    server = int(ctx.lookup(key, timeout_s=60).rpartition(":")[2])
    while step < steps:
        while not _alive(server):  # the client notices after its timeout, then looks again
            if ctx.sleep(client_timeout_s):
                return
            server = int(ctx.lookup(key, timeout_s=60).rpartition(":")[2])
        if ctx.sleep(step_s):
            return
        step += 1
        _append(out, {"event": "step", "step": step, "t": time.time()})
        tmp = ckpt + ".tmp"
        with open(tmp, "w") as f:
            f.write(str(step))
        os.replace(tmp, ckpt)


def game_service(ctx, out: str, game_s: float = 0.1) -> None:
    """An evaluator-like service: plays "games" of ``game_s`` until stopped, one line
    per finished game; a restart goes on with the next game (none replayed)."""
    played = len([r for r in _read(out) if r["event"] == "game"])
    while True:
        if ctx.sleep(game_s):  # a game cut short is not finished
            return
        _append(out, {"event": "game", "id": played, "pid": os.getpid()})
        played += 1


def _read(path: str) -> list[dict]:
    if not os.path.exists(path):
        return []
    records = []
    with open(path) as f:
        for line in f:
            try:
                records.append(json.loads(line))
            except json.JSONDecodeError:
                continue  # a torn last line
    return records


def _last_step(out: str) -> int | None:
    steps = [r["step"] for r in _read(out) if r["event"] == "step"]
    return steps[-1] if steps else None


def _ckpt_step(out: str) -> int | None:
    try:
        with open(out + ".ckpt") as f:
            return int(f.read())
    except FileNotFoundError:
        return None


def _restore_ckpt(kw: dict) -> int:
    step = _ckpt_step(kw["out"])
    if step is None:
        raise FileNotFoundError(kw["out"] + ".ckpt")
    return step


def toy_learner(ctx, workdir: str, num_steps: int, batches: int) -> None:
    """A learner on the shared loop (``learners.common.training``) whose data runs dry
    after ``batches`` batches, like one waiting for a Reverb sample: its iterator
    then blocks (writing ``WORKDIR/waiting``) until the node is stopped."""
    import flax.struct
    import jax
    import jax.numpy as jnp
    import ml_collections
    import numpy as np

    from learners.common.training import run_training
    from pipeline.nodes import close_when_stopped
    from pipeline.replay.iterators import BatchIterator

    @flax.struct.dataclass
    class State:
        step: jax.Array
        w: jax.Array  # float32 [3]

    class Trickle(BatchIterator):
        def _producer_targets(self):
            return [self._produce]

        def _produce(self):
            for i in range(batches):
                if not self._put({"x": np.full((2, 3), i, np.float32)}):
                    return
            with open(os.path.join(workdir, "waiting"), "w") as f:
                f.write(str(time.time()))
            self._closed.wait()

    config = ml_collections.ConfigDict(
        dict(
            num_steps=num_steps,
            log_every=1,
            eval_every=10**6,
            checkpoint_every=10**6,  # only the stop's save writes a checkpoint
            keep_checkpoints=2,
            tensorboard=False,
            prefetch=2,
            usage_window=1,
            max_train_seconds=0.0,
            budget_clock="wall",
            peak_flops=0.0,
        )
    )

    @jax.jit
    def train_step(state, batch):
        w = 0.9 * state.w + 0.1 * jnp.mean(batch["x"], 0)
        return State(state.step + 1, w), {"loss": jnp.sum(w**2)}

    run_training(
        config,
        lambda batch: State(jnp.array(0, jnp.int32), jnp.zeros(3, jnp.float32)),
        train_step,
        lambda start: close_when_stopped(ctx, Trickle(prefetch=2)),
        workdir,
        log_fn=print,
        dummy_batch={"x": np.zeros((2, 3), np.float32)},
    )


def _chaos_observers() -> dict:
    from pipeline.chaos.observers import Observer

    return {
        "table_service": Observer(
            "replay", client_timeout_s=lambda kw: kw.get("client_timeout_s", 0.5)
        ),
        "heartbeat_service": Observer("feeder"),
        "client_job": Observer(
            "learner",
            progress=lambda kw: _last_step(kw["out"]),
            checkpoint=lambda kw: _ckpt_step(kw["out"]),
            target=lambda kw: kw["steps"],
            interval=lambda kw: 1,
            restores=_restore_ckpt,
        ),
        "game_service": Observer(
            "evaluator",
            finished=lambda kw: [str(r["id"]) for r in _read(kw["out"]) if r["event"] == "game"],
        ),
    }


CHAOS_OBSERVERS = _chaos_observers()


def forgetful_game_service(ctx, out: str, game_s: float = 0.1) -> None:
    """A buggy evaluator: a restart starts a new game file (finished games lost)."""
    if ctx.attempt and os.path.exists(out):
        os.remove(out)
    played = 0
    while not ctx.sleep(game_s):
        _append(out, {"event": "game", "id": f"{ctx.attempt}.{played}", "pid": os.getpid()})
        played += 1


CHAOS_OBSERVERS["forgetful_game_service"] = CHAOS_OBSERVERS["game_service"]


def fails_once(ctx, out: str) -> None:
    """Raises on its first attempt; a restarted one finishes."""
    _append(out, {"event": "start", "attempt": ctx.attempt, "pid": os.getpid()})
    if not ctx.attempt:
        raise RuntimeError("the first attempt fails")
