"""A Ray cluster of separate ``ray start`` processes on loopback, for tests/test_ray_cluster.py.

Every node is bound to 127.0.0.1 (``--node-ip-address 127.0.0.1``; all its servers listen there
only), has its own temp dir and ports, and its own session: its ``ray start`` is started with
``start_new_session``, and every process of the node inherits the session, so a node is killed
by killing its session, and nothing else on the machine is touched (``ray stop`` stops every
Ray process of the machine). :class:`Tracker` records each process of the cluster and of the
driver, also those that leave the session (the reward sandbox's workers start their own), so
that a test can check that none is left.

Ray rewrites 127.0.0.1 to the machine's outward address unless it runs in its single-machine
mode (``RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER=0``, :data:`evonav.rl.ray_backend.SINGLE_MACHINE_ENV`),
and refuses to start a worker node in that mode. The nodes' ``ray start`` runs through
:data:`START`, which keeps the addresses it is given as they are and lets the worker node
start; the node's processes and the driver run in the single-machine mode (:meth:`env`).
"""

from __future__ import annotations

import os
import secrets
import signal
import socket
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import psutil

from evonav.rl.ray_backend import SINGLE_MACHINE_ENV

#: ``python -c`` body of a node's ``ray start`` (see the module docstring).
START = ("import ray._private.services as s, ray._private.ray_constants as c; "
         "s.resolve_ip_for_localhost = lambda host: host; c.ENABLE_RAY_CLUSTER = True; "
         "from ray.scripts.scripts import main; main()")

#: Attempts to start one node: under load Ray's raylet can give up on its slow-starting
#: dashboard agent (a fixed 15 s wait) and the node does not come up; the next attempt does.
NODE_ATTEMPTS = 3


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def alive(proc: psutil.Process) -> bool:
    try:
        return proc.is_running() and proc.status() != psutil.STATUS_ZOMBIE
    except psutil.Error:
        return False


class Tracker:
    """Polls the process table: every process in one of ``sessions`` or whose parent was seen
    is recorded (as a ``psutil.Process``, which tells a reused pid from the one it saw)."""

    def __init__(self, period_s: float = 0.2) -> None:
        self.sessions: set[int] = set()
        self.seen: dict[int, psutil.Process] = {}
        self.what: dict[int, str] = {}
        self._stop = threading.Event()
        self._lock = threading.Lock()
        self._thread = threading.Thread(target=self._run, args=(period_s,), daemon=True)
        self._thread.start()

    def _run(self, period_s: float) -> None:
        while not self._stop.is_set():
            self.poll()
            self._stop.wait(period_s)

    def poll(self) -> None:
        with self._lock:
            for p in psutil.process_iter(["ppid"]):
                try:
                    if p.pid in self.seen and self.seen[p.pid].create_time() == p.create_time():
                        continue
                    if os.getsid(p.pid) in self.sessions or p.info["ppid"] in self.seen:
                        self.seen[p.pid] = p
                        self.what[p.pid] = " ".join(p.cmdline())[:160]
                except (OSError, psutil.Error):
                    continue

    def in_session(self, sid: int) -> list[psutil.Process]:
        out = []
        for p in psutil.process_iter():
            try:
                if os.getsid(p.pid) == sid and alive(p):
                    out.append(p)
            except (OSError, psutil.Error):
                continue
        return out

    def left(self) -> list[psutil.Process]:
        """The recorded processes that still run."""
        self.poll()
        return [p for p in self.seen.values() if alive(p)]

    def close(self) -> None:
        self._stop.set()
        self._thread.join(5)


@dataclass
class Node:
    name: str
    sid: int
    temp_dir: Path
    log: Path
    node_id: str = ""
    ports: dict[str, int] = field(default_factory=dict)


class LoopbackCluster:
    """Start with :meth:`start_node` (the first is the head), kill one node with :meth:`kill`,
    end with :meth:`stop`; :meth:`close` (a finalizer) kills whatever is left."""

    def __init__(self, root: Path) -> None:
        self.root = Path(root)
        self.root.mkdir(parents=True, exist_ok=True)
        self.token = secrets.token_hex(32)
        self.nodes: list[Node] = []
        self.tracker = Tracker()
        self.address = ""
        self.metric_port = free_port()

    def env(self) -> dict[str, str]:
        """The environment of the nodes and the driver: its own auth token and ports, the
        single-machine mode, and one bytecode cache for all of them (under the cluster's
        folder: a dozen fresh Python processes import Ray and torch, compiled once)."""
        env = {k: v for k, v in os.environ.items() if k != "PYTHONDONTWRITEBYTECODE"}
        return {**env, "RAY_AUTH_TOKEN": self.token, SINGLE_MACHINE_ENV: "0",
                "RAY_USAGE_STATS_ENABLED": "0", "PYTHONPYCACHEPREFIX": str(self.root / "pyc"),
                "AUTOSCALER_METRIC_PORT": str(self.metric_port)}  # else a fixed port, 44217

    def start_node(self, name: str, *, num_cpus: int = 1, timeout_s: float = 240) -> Node:
        head = not self.nodes
        for attempt in range(1, NODE_ATTEMPTS + 1):
            node = self._start(name, head, num_cpus, attempt, timeout_s)
            if node is not None:
                self.nodes.append(node)
                return node
        raise RuntimeError(f"node {name} did not start in {NODE_ATTEMPTS} attempts; last log:\n"
                           + (self.root / f"{name}-{NODE_ATTEMPTS}.log").read_text()[-3000:])

    def _start(self, name: str, head: bool, num_cpus: int, attempt: int,
               timeout_s: float) -> Node | None:
        temp = self.root / f"{name}{attempt}"
        ports = {k: free_port() for k in ("node-manager-port", "object-manager-port",
                                          "metrics-export-port", "dashboard-agent-listen-port",
                                          "dashboard-agent-grpc-port", "runtime-env-agent-port")}
        cmd = [sys.executable, "-c", START, "start", "--node-ip-address", "127.0.0.1",
               "--temp-dir", str(temp), "--num-cpus", str(num_cpus), "--num-gpus", "0",
               "--object-store-memory", str(100 << 20), "--disable-usage-stats"]
        if head:
            ports["port"] = free_port()
            ports["ray-client-server-port"] = free_port()
            self.address = f"127.0.0.1:{ports['port']}"
            cmd += ["--head", "--include-dashboard=false"]
        else:
            cmd += ["--address", self.address]
        for k, v in ports.items():
            cmd += [f"--{k}", str(v)]
        log = self.root / f"{name}-{attempt}.log"
        with open(log, "wb") as f:
            proc = subprocess.Popen(cmd, env=self.env(), stdin=subprocess.DEVNULL, stdout=f,
                                    stderr=subprocess.STDOUT, start_new_session=True)
        self.tracker.sessions.add(proc.pid)
        node = Node(name, proc.pid, temp, log, ports=ports)
        try:
            rc = proc.wait(timeout_s)
        except subprocess.TimeoutExpired:
            rc = None
        node.node_id = self._node_id(node) if rc == 0 else ""
        if node.node_id:
            return node
        self.kill(node)
        return None

    def _node_id(self, node: Node) -> str:
        for p in self.tracker.in_session(node.sid):
            try:
                for arg in p.cmdline():
                    if arg.startswith("--node_id="):
                        return arg.split("=", 1)[1]
            except psutil.Error:
                continue
        return ""

    def run_driver(self, args: list[str], log: Path) -> subprocess.Popen:
        """A driver process (``python args...``) in its own session, in the nodes' environment."""
        with open(log, "wb") as f:
            proc = subprocess.Popen([sys.executable, *args], env=self.env(), stdout=f,
                                    stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                    start_new_session=True)
        self.tracker.sessions.add(proc.pid)
        return proc

    def training_on(self, node: Node) -> bool:
        """Whether a training worker runs on ``node``: a process forked by a forkserver (the
        isolated worker of :mod:`evonav.rl.local_pool`) in the node's session."""
        procs = self.tracker.in_session(node.sid)
        servers = set()
        for p in procs:
            try:
                if "multiprocessing.forkserver" in " ".join(p.cmdline()):
                    servers.add(p.pid)
            except psutil.Error:
                continue
        for p in procs:
            try:
                if p.pid in servers and p.ppid() in servers:
                    return True
            except psutil.Error:
                continue
        return False

    def kill(self, node: Node) -> None:
        """SIGKILL every process of ``node``'s session, now (a node crash)."""
        for _ in range(20):
            procs = self.tracker.in_session(node.sid)
            if not procs:
                return
            for p in procs:
                try:
                    p.send_signal(signal.SIGKILL)
                except psutil.Error:
                    pass
            psutil.wait_procs(procs, timeout=2)

    def stop(self, grace_s: float = 10, settle_s: float = 20) -> list[psutil.Process]:
        """Stop every node as ``ray stop`` does (SIGTERM, SIGKILL after ``grace_s``), then give
        every recorded process ``settle_s`` to end by itself (the ones outside the nodes'
        sessions too: nothing kills those here); return the ones still running."""
        procs = [p for n in self.nodes for p in self.tracker.in_session(n.sid)]
        for p in procs:
            try:
                p.send_signal(signal.SIGTERM)
            except psutil.Error:
                pass
        psutil.wait_procs(procs, timeout=grace_s)
        for n in self.nodes:
            self.kill(n)
        deadline = time.monotonic() + settle_s
        left = self.tracker.left()
        while left and time.monotonic() < deadline:
            time.sleep(0.5)
            left = self.tracker.left()
        return left

    def close(self) -> None:
        """SIGKILL whatever of the cluster and its drivers still runs."""
        for n in self.nodes:
            self.kill(n)
        for p in self.tracker.left():
            try:
                p.kill()
            except psutil.Error:
                pass
        self.tracker.close()
