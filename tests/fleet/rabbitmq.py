"""A RabbitMQ cluster with its MQTT plugin on this machine, for the fleet tests.

Debian's `rabbitmq-server` drops to the `rabbitmq` user, so every node's directories belong to
it; `rabbitmqctl` needs the server's Erlang cookie, which we copy into a private HOME instead
of root's. Each node gets its own name, AMQP, MQTT and distribution ports.
"""

from __future__ import annotations

import os
import pwd
import shutil
import signal
import subprocess
import tempfile
import time
from pathlib import Path

from tests.brokers import free_port

# the server itself, not Debian's /usr/sbin wrapper: that one `su`s into a session of its own,
# where a kill of our process group would not reach the Erlang VM
SERVER = "/usr/lib/rabbitmq/bin/rabbitmq-server"
CTL = shutil.which("rabbitmqctl") or "/usr/sbin/rabbitmqctl"
COOKIE = Path("/var/lib/rabbitmq/.erlang.cookie")


def available() -> str | None:
    """None when a cluster can run here, else why not (the skip reason)."""
    if not os.path.exists(SERVER):
        return "needs rabbitmq-server (apt-get install rabbitmq-server)"
    if os.geteuid() != 0:
        return "starts rabbitmq-server as its own user: needs root"
    try:
        pwd.getpwnam("rabbitmq")
    except KeyError:
        return "needs the rabbitmq user that Debian's package creates"
    return None


def _listening(port: int) -> bool:
    import socket

    with socket.socket() as s:
        s.settimeout(0.2)
        return s.connect_ex(("127.0.0.1", port)) == 0


class Node:
    def __init__(self, name: str, base: Path, home: Path) -> None:
        self.name = f"{name}@localhost"
        self.dir = base / name
        self.home = home
        self.amqp_port, self.mqtt_port, self.dist_port = free_port(), free_port(), free_port()
        self.proc: subprocess.Popen[bytes] | None = None

    @property
    def url(self) -> str:
        return f"mqtt://127.0.0.1:{self.mqtt_port}"

    def start(self) -> None:
        for sub in ("mnesia", "log"):
            (self.dir / sub).mkdir(parents=True, exist_ok=True)
        (self.dir / "plugins").write_text("[rabbitmq_mqtt].\n")
        (self.dir / "rabbitmq.conf").write_text(
            f"listeners.tcp.default = 127.0.0.1:{self.amqp_port}\n"
            f"mqtt.listeners.tcp.default = 127.0.0.1:{self.mqtt_port}\n"
            "mqtt.allow_anonymous = true\nloopback_users = none\n")
        uid, gid = pwd.getpwnam("rabbitmq").pw_uid, pwd.getpwnam("rabbitmq").pw_gid
        for p in [self.dir, *self.dir.rglob("*")]:
            os.chown(p, uid, gid)
        env = dict(os.environ, HOME="/var/lib/rabbitmq", RABBITMQ_NODENAME=self.name,
                   RABBITMQ_DIST_PORT=str(self.dist_port), RABBITMQ_MNESIA_BASE=str(self.dir / "mnesia"),
                   RABBITMQ_LOG_BASE=str(self.dir / "log"),
                   RABBITMQ_ENABLED_PLUGINS_FILE=str(self.dir / "plugins"),
                   RABBITMQ_CONFIG_FILE=str(self.dir / "rabbitmq.conf"))
        self.proc = subprocess.Popen([SERVER], env=env, cwd="/var/lib/rabbitmq", user="rabbitmq",
                                     group="rabbitmq", stdout=subprocess.DEVNULL,
                                     stderr=subprocess.DEVNULL, start_new_session=True)

    def wait_ready(self, timeout_s: float = 120.0) -> None:
        deadline = time.monotonic() + timeout_s
        while not _listening(self.mqtt_port):
            if self.proc is not None and self.proc.poll() is not None:
                raise RuntimeError(f"{self.name} exited ({self.proc.returncode}); logs in {self.dir}/log")
            if time.monotonic() > deadline:
                raise RuntimeError(f"{self.name}: MQTT port {self.mqtt_port} not up in {timeout_s} s")
            time.sleep(0.2)

    def ctl(self, *args: str, timeout_s: float = 120.0) -> str:
        r = subprocess.run([CTL, "-n", self.name, *args], env=dict(os.environ, HOME=str(self.home)),
                           capture_output=True, text=True, timeout=timeout_s)
        if r.returncode != 0:
            raise RuntimeError(f"rabbitmqctl {' '.join(args)} on {self.name}: {r.stderr.strip()}")
        return r.stdout

    def kill(self) -> None:
        """kill -9 the whole node (the Erlang VM and its helpers), as a crash would."""
        if self.proc is not None and self.proc.poll() is None:
            try:
                os.killpg(self.proc.pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
            self.proc.wait(10)


class Cluster:
    """`size` clustered nodes, each with its own MQTT port.

    Three by default: RabbitMQ 3.10's MQTT plugin tracks client ids in a Raft group, so a
    cluster that loses its majority refuses new MQTT connections (they time out) while the
    open ones go on. With three nodes one can die and clients fail over to the others.
    """

    def __init__(self, size: int = 3) -> None:
        self.base = Path(tempfile.mkdtemp(prefix="gs-rmq-"))
        os.chmod(self.base, 0o755)
        self.home = self.base / "home"
        self.home.mkdir()
        shutil.copy(COOKIE, self.home / ".erlang.cookie")
        os.chmod(self.home / ".erlang.cookie", 0o400)
        self.nodes = [Node(f"gsrmq{i + 1}", self.base, self.home) for i in range(size)]

    def start(self) -> None:
        for n in self.nodes:
            n.start()
        for n in self.nodes:
            n.wait_ready()
        for other in self.nodes[1:]:
            other.ctl("stop_app")
            other.ctl("join_cluster", self.nodes[0].name)
            other.ctl("start_app")
            other.wait_ready()

    def stop(self) -> None:
        for n in self.nodes:
            n.kill()
        shutil.rmtree(self.base, ignore_errors=True)
