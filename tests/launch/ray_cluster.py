"""A Ray cluster of several Ray nodes on this machine, started with the ``ray`` CLI (tests).

Each Ray node is one ``ray start --block`` in its own process group, with its
own ``--temp-dir`` under ``root``, its own loopback IP (``node_ip``: head
127.0.0.10, worker i 127.0.0.(10 + i); the driver attaches to the head's
raylet by that IP, and Ray would turn 127.0.0.1 into the machine's address),
free ports and a small object store. The nodes share a fresh auth token
(``RAY_AUTH_MODE=token``); ``driver_env()`` is what a driver process needs to
join. ``kill(index)`` SIGKILLs one worker node (raylet, agents, Ray workers:
a lost machine); ``stop()`` kills every process this cluster started (found
by a marker in their environment), never another Ray instance.

The head's GCS declares a node dead after 3 missed health checks 0.5 s apart
(``RAY_health_check_*``), so that Ray restarts its actors soon.
"""

from __future__ import annotations

import json
import os
import secrets
import signal
import socket
import subprocess
import sys
import time

_MARKER = "VQMP_TEST_RAY_CLUSTER"  # in the environment of every process of the cluster
_NODE_MARKER = "VQMP_TEST_RAY_NODE"  # and the index of its Ray node (workers inherit it)
_HEALTH_CHECK = {
    "RAY_health_check_initial_delay_ms": "1000",
    "RAY_health_check_period_ms": "500",
    "RAY_health_check_timeout_ms": "500",
    "RAY_health_check_failure_threshold": "3",
}
_OBJECT_STORE_BYTES = 100 * 1024 * 1024  # Ray's minimum is 75 MiB
HEAD_IP_SUFFIX = 10  # the head is 127.0.0.10, worker i 127.0.0.(10 + i)


def node_ip(index: int) -> str:
    """The loopback IP of Ray node ``index`` (0: the head)."""
    return f"127.0.0.{HEAD_IP_SUFFIX + index}"


class RayStartError(RuntimeError):
    """A ``ray start`` exited or did not report a running node (``log_tail``: its log's end)."""

    def __init__(self, message: str, log_tail: str = ""):
        super().__init__(message)
        self.log_tail = log_tail


def free_ports(count: int) -> list[int]:
    """``count`` distinct TCP ports free on this machine a moment ago."""
    sockets = [socket.socket() for _ in range(count)]
    try:
        for s in sockets:
            s.bind(("", 0))
        return [s.getsockname()[1] for s in sockets]
    finally:
        for s in sockets:
            s.close()


def _nice_10() -> None:
    """Runs the process at niceness 10 (not more, when its parent has it already)."""
    os.nice(max(0, 10 - os.nice(0)))


def _ray_cli() -> str:
    return os.path.join(os.path.dirname(sys.executable), "ray")


class LocalRayCluster:
    """A head node and ``len(workers)`` worker nodes (see the module docstring).

    Args:
      root: a short folder for the nodes' temp dirs (Unix socket paths under
        it must stay below 108 characters).
      log_dir: where each ``ray start`` writes its output (default ``root``).
      head_cpus / head_resources: the head's ``--num-cpus`` and custom resources.
      workers: one (num_cpus, custom resources) per worker node.
    """

    def __init__(
        self,
        root: str,
        head_cpus: int = 2,
        head_resources: dict | None = None,
        workers: list[tuple[int, dict]] = ((1, {"worker_node": 1}),),
        start_timeout_s: float = 60.0,
        log_dir: str | None = None,
    ):
        self.root = root
        self.log_dir = log_dir or root
        self.start_timeout_s = start_timeout_s
        self.id = secrets.token_hex(8)
        self.token = secrets.token_hex(32)
        self.procs: list[subprocess.Popen] = []
        self.logs: list[str] = []
        self.ips: list[str] = []
        self.address = ""
        os.makedirs(root, exist_ok=True)
        self._head_cpus, self._head_resources = head_cpus, head_resources or {}
        self._workers = list(workers)

    def driver_env(self) -> dict:
        """The environment a driver process joining the cluster needs."""
        env = dict(os.environ)
        env.update(
            {
                _MARKER: self.id,
                "RAY_AUTH_MODE": "token",
                "RAY_AUTH_TOKEN": self.token,
                "RAY_USAGE_STATS_ENABLED": "0",
                "PYTHONPATH": os.pathsep.join(filter(None, [os.getcwd(), env.get("PYTHONPATH")])),
            }
        )
        env.pop("RAY_AUTH_TOKEN_PATH", None)
        env.pop("RAY_ADDRESS", None)
        return env

    def _start_node(self, index: int, cpus: int, resources: dict, head: bool) -> None:
        if not os.path.exists(_ray_cli()):
            raise RayStartError(f"no ray CLI at {_ray_cli()}")
        ip = node_ip(index)
        temp_dir = os.path.join(self.root, f"n{index}")
        os.makedirs(temp_dir, exist_ok=True)
        ports = free_ports(24)
        args = [
            _ray_cli(), "start", "--block", "--node-ip-address", ip, "--temp-dir", temp_dir,
            "--num-cpus", str(cpus), "--resources", json.dumps(resources),
            "--object-store-memory", str(_OBJECT_STORE_BYTES), "--disable-usage-stats",
            "--node-manager-port", str(ports[0]), "--object-manager-port", str(ports[1]),
            "--dashboard-agent-listen-port", str(ports[2]),
            "--dashboard-agent-grpc-port", str(ports[3]),
            "--runtime-env-agent-port", str(ports[4]), "--metrics-export-port", str(ports[5]),
            "--worker-port-list", ",".join(map(str, ports[8:])),
        ]  # fmt: skip
        if head:
            self.address = f"{ip}:{ports[6]}"
            args += ["--head", "--port", str(ports[6]), "--ray-client-server-port", str(ports[7])]
            args += ["--include-dashboard", "false", "--dashboard-port", str(free_ports(1)[0])]
        else:
            args += ["--address", self.address]
        env = self.driver_env()
        env[_NODE_MARKER] = str(index)
        if head:
            env.update(_HEALTH_CHECK)
        log_path = os.path.join(self.log_dir, f"ray_node{index}.log")
        with open(log_path, "w") as log:
            proc = subprocess.Popen(
                args,
                stdout=log,
                stderr=subprocess.STDOUT,
                env=env,
                start_new_session=True,  # its own process group: kill() takes the whole node
                preexec_fn=_nice_10,  # below the machine's other work
            )
        self.procs.append(proc)
        self.logs.append(log_path)
        self.ips.append(ip)
        deadline = time.monotonic() + self.start_timeout_s
        while "Ray runtime started" not in self.log(index):
            text = self.log(index)
            failed = "Traceback (most recent call last)" in text  # it may not exit (--block)
            if proc.poll() is not None or failed or time.monotonic() > deadline:
                if proc.poll() is not None:
                    state = f"exited with {proc.returncode}"
                else:
                    state = "failed" if failed else f"timed out after {self.start_timeout_s:g} s"
                time.sleep(0.5 if failed else 0)  # the rest of the traceback
                text = self.log(index)
                last = next((line for line in reversed(text.splitlines()) if line.strip()), "")
                raise RayStartError(
                    f"ray start of node {index} ({ip}) {state}: {last.strip()} (log: {log_path})",
                    text[-3000:],
                )
            time.sleep(0.2)

    def start(self) -> LocalRayCluster:
        """Starts the head, then the workers; raises ``RayStartError`` (with the log)."""
        try:
            self._start_node(0, self._head_cpus, self._head_resources, head=True)
            for i, (cpus, resources) in enumerate(self._workers, start=1):
                self._start_node(i, cpus, resources, head=False)
        except BaseException:
            self.stop()
            raise
        return self

    def log(self, index: int) -> str:
        try:
            with open(self.logs[index]) as f:
                return f.read()
        except (OSError, IndexError):
            return ""

    def kill(self, index: int) -> None:
        """SIGKILLs every process of Ray node ``index`` (> 0: a worker) at once.

        Its ``ray start`` group (raylet, agents) and its Ray workers, which run
        in sessions of their own, are found by the node's environment marker.
        """
        if index == 0:
            raise ValueError("kill() takes a worker node; stop() ends the head")
        proc = self.procs[index]
        if proc.poll() is None:  # not reaped yet: its group id is still its own
            os.killpg(proc.pid, signal.SIGKILL)
        for pid in self._own_pids(node=index):
            try:
                os.kill(pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
        proc.wait(10)

    def _own_pids(self, node: int | None = None) -> list[int]:
        """Processes of this cluster (of its Ray node ``node`` only, if given), by marker."""
        markers = {f"{_MARKER}={self.id}".encode()}
        if node is not None:
            markers.add(f"{_NODE_MARKER}={node}".encode())
        pids = []
        for name in os.listdir("/proc"):
            if not name.isdigit() or int(name) == os.getpid():
                continue
            try:
                with open(f"/proc/{name}/environ", "rb") as f:
                    if markers <= set(f.read().split(b"\0")):
                        pids.append(int(name))
            except OSError:
                continue
        return pids

    def stop(self, grace_s: float = 2.0) -> None:
        """Ends every process of this cluster: SIGTERM, then SIGKILL after ``grace_s``."""
        for proc in self.procs:
            if proc.poll() is None:
                os.killpg(proc.pid, signal.SIGTERM)
        deadline = time.monotonic() + grace_s
        while time.monotonic() < deadline and any(p.poll() is None for p in self.procs):
            time.sleep(0.2)
        for pid in self._own_pids():  # what outlived the grace period or left the groups
            try:
                os.kill(pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
        for proc in self.procs:
            if proc.poll() is None:  # not reaped yet: its group id is still its own
                try:
                    os.killpg(proc.pid, signal.SIGKILL)
                except ProcessLookupError:
                    pass
            proc.wait(10)

    def __enter__(self) -> LocalRayCluster:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()
