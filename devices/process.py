"""Child processes that do not outlive the process that started them: one kit for all of them.

Two kinds of children:

- **Helpers** (the teleop relay, the MAVLink forwarder, the embedded MQTT broker): a Python
  module run as `python -m MODULE --fd N`, talking to its parent over one `devices/channel.py`
  socket pair. The parent side is `Helper`, the child side `helper_main`; both follow one
  convention:

  1. the parent spawns the child with its end of the channel (`--fd`, nothing else on the
     command line: settings and secrets travel only on the channel);
  2. the parent sends the init, one `INIT` message (JSON; `parent` and `log_level` added);
  3. the child sets itself up (signals, die-with-parent plus a ppid check, logging), binds what
     it serves, and answers with one `READY` message: JSON with what it bound, or
     `{"error": text}`; `helper_ready` also renices it and freezes its start-up objects
     (`gc.freeze`);
  4. from then on each side reads the other through one reader; EOF means the other side is
     gone: the child exits, the parent counts the child dead (`Helper.dead`);
  5. the parent stops it by closing the channel, waiting, and killing it if it must.

- **Plain children** (the demo's simulator, ArduPilot SITL): any command, started by
  `start_process` (it dies with us) and stopped by `stop_process` (a signal, a wait, a kill).
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import gc
import inspect
import logging
import os
import select
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Awaitable, Callable, Sequence
from typing import Any, Literal

from groundstation.devices.channel import MAX_MESSAGE, decode_json, encode_json, serve, socketpair

INIT = b"I"  # parent -> child, first: JSON, the child's settings (and `parent`, `log_level`)
READY = b"P"  # child -> parent, once: JSON, what it bound (with `pid`), or {"error": text}

log = logging.getLogger(__name__)


def die_with_parent() -> None:
    """Ask the kernel for SIGTERM when our parent dies (Linux PR_SET_PDEATHSIG; elsewhere nothing).

    Called in a child (as `subprocess.Popen(preexec_fn=die_with_parent)`, or first thing in it):
    a simulator, SITL or relay process then never stays behind a killed parent, holding its ports.
    The signal comes when the parent's *thread* that forked exits: fork from a long-lived one.
    """
    if sys.platform.startswith("linux"):
        with contextlib.suppress(OSError, AttributeError):
            import ctypes

            ctypes.CDLL(None, use_errno=True).prctl(1, signal.SIGTERM, 0, 0, 0)  # PR_SET_PDEATHSIG = 1


def spawn_module(module: str, args: list[str], pass_fds: tuple[int, ...] = (),
                 stdout: int | None = None) -> subprocess.Popen[bytes]:
    """Start `python -m module args...` with this source tree first on its path.

    The child imports the same code as this process (a source checkout or an installed
    package alike). Call it from a long-lived thread (see `die_with_parent`), which the event
    loop's thread is; it does not block (the fork and exec are quick, nothing is awaited).
    """
    # the folder holding the `groundstation` package (this file: groundstation/devices/process.py)
    root = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    env = dict(os.environ)
    env["PYTHONPATH"] = root + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
    return subprocess.Popen([sys.executable, "-m", module, *args], pass_fds=pass_fds, env=env, stdout=stdout)


def renice(delta: int, who: str) -> None:
    """Add `delta` to this process's niceness (negative: scheduled before the rest when woken).

    Needs the permission for a negative delta (root, or CAP_SYS_NICE); without it, a log line
    says so and the process runs at its parent's priority.
    """
    if not delta:
        return
    try:
        os.setpriority(os.PRIO_PROCESS, 0, os.getpriority(os.PRIO_PROCESS, 0) + delta)
    except OSError as exc:
        log.info("%s: niceness %+d not applied (%s); running at the parent's priority",
                 who, delta, exc.strerror)


# ------------------------------------------------------------------ plain children


def start_process(argv: Sequence[str], **popen: Any) -> subprocess.Popen[Any]:
    """Start `argv` so that it dies with this process (PR_SET_PDEATHSIG, Linux), with `Popen`'s
    keyword arguments as given (`start_new_session=True` keeps our Ctrl-C from reaching it).
    Call it from a long-lived thread (see `die_with_parent`)."""
    return subprocess.Popen(list(argv), preexec_fn=die_with_parent if sys.platform.startswith("linux") else None,
                            **popen)


def stop_process(proc: subprocess.Popen[Any] | None, timeout_s: float = 5.0, sig: int | None = signal.SIGTERM,
                 kill_wait_s: float = 2.0) -> int | None:
    """Stop a child: `sig` (None: none, it was asked another way), wait `timeout_s`, then SIGKILL
    and wait `kill_wait_s`. Returns its exit code (None if it still has not exited)."""
    if proc is None:
        return None
    if proc.poll() is None:
        if sig is not None:
            with contextlib.suppress(ProcessLookupError):
                proc.send_signal(sig)
        try:
            proc.wait(timeout_s)
        except subprocess.TimeoutExpired:
            proc.kill()
            with contextlib.suppress(subprocess.TimeoutExpired):
                proc.wait(kill_wait_s)
    return proc.poll()


# ------------------------------------------------------------------ helpers: the parent's side


class HelperStartError(RuntimeError):
    """A helper did not get ready. `kind`: "timeout" (no READY in time), "exited" (the channel
    closed first) or "error" (it reported one: `str(exc)` is its text as it sent it)."""

    def __init__(self, text: str, kind: Literal["timeout", "exited", "error"] = "error") -> None:
        super().__init__(text)
        self.kind = kind


class Helper:
    """The parent's side of one helper process (`python -m module --fd N`) and its channel.

    Args:
        module: the child's module (its `main` runs `helper_main`).
        name: what the log lines and errors call it ("relay", "MAVLink forwarder").
        dispatch: called with each message after READY (on the event loop's thread).
        on_eof: called once when the channel closes (the child died, or `close` was called).
        buffer: the channel's socket buffers (None: the system's default).
    """

    def __init__(self, module: str, name: str, dispatch: Callable[[bytes], None] | None = None,
                 on_eof: Callable[[], None] | None = None, buffer: int | None = None) -> None:
        self.module = module
        self.name = name
        self.dispatch = dispatch
        self.on_eof = on_eof
        self.buffer = buffer
        self.proc: subprocess.Popen[bytes] | None = None
        self.sock: socket.socket | None = None
        self.info: dict[str, Any] = {}  # the READY message
        self.dead = asyncio.Event()
        self.stream_errors = 0  # messages `dispatch` raised on
        self._ready: asyncio.Future[dict[str, Any]] | None = None
        self._reading = False

    # ------------------------------------------------------------ start

    def spawn(self, init: dict[str, Any]) -> None:
        """Start the child and send it the init (from a long-lived thread: the loop's)."""
        mine, theirs = socketpair(self.buffer)
        try:
            self.proc = spawn_module(self.module, ["--fd", str(theirs.fileno())], pass_fds=(theirs.fileno(),))
        finally:
            theirs.close()
        self.sock = mine
        self.info = {}
        self.dead.clear()
        level = logging.getLogger("groundstation").getEffectiveLevel() or logging.INFO
        msg = encode_json(INIT, {"parent": os.getpid(), "log_level": level, **init})
        mine.setblocking(True)
        try:
            mine.send(msg)  # the secrets go on the channel, never on the command line
        finally:
            mine.setblocking(False)

    async def start(self, init: dict[str, Any], timeout_s: float) -> dict[str, Any]:
        """Spawn, send the init, read the channel, and wait for READY (its info).

        Raises:
            HelperStartError: it did not get ready (the child is then killed).
        """
        loop = asyncio.get_running_loop()
        self.spawn(init)
        self._ready = loop.create_future()
        self.attach()
        try:
            info = await asyncio.wait_for(self._ready, timeout_s)
        except TimeoutError:
            self.kill()
            raise HelperStartError(f"the {self.name} process did not start within {timeout_s:g} s",
                                   kind="timeout") from None
        finally:
            self._ready = None
        return self._check(info)

    def start_blocking(self, init: dict[str, Any], timeout_s: float) -> dict[str, Any]:
        """`start` for a caller that cannot await (start-up): blocks until READY; call `attach`
        (on the loop's thread) afterwards to read the channel."""
        self.spawn(init)
        return self.wait_ready_blocking(timeout_s)

    def wait_ready_blocking(self, timeout_s: float) -> dict[str, Any]:
        """Block (any thread) until READY, after `spawn`. Raises `HelperStartError`."""
        sock = self.sock
        assert sock is not None
        deadline = time.monotonic() + timeout_s
        while True:
            left = deadline - time.monotonic()
            if left <= 0 or not select.select([sock], [], [], left)[0]:
                self.kill()
                raise HelperStartError(f"the {self.name} process did not start within {timeout_s:g} s",
                                       kind="timeout")
            try:
                msg = sock.recv(MAX_MESSAGE)
            except (BlockingIOError, InterruptedError):
                continue
            if not msg:
                self.kill()
                raise HelperStartError(f"the {self.name} process exited at start-up (see its log above)", "exited")
            if msg[:1] == READY:
                return self._check(decode_json(msg))

    def _check(self, info: dict[str, Any]) -> dict[str, Any]:
        if "error" in info:
            self.kill()
            raise HelperStartError(str(info["error"]), "exited" if info.get("exited") else "error")
        self.info = info
        return info

    # ------------------------------------------------------------ the channel

    def attach(self) -> None:
        """Read the channel on the running loop (`dispatch`, EOF -> `on_eof`)."""
        if self.sock is not None and not self._reading:
            asyncio.get_running_loop().add_reader(self.sock.fileno(), self._readable)
            self._reading = True

    def send(self, msg: bytes) -> bool:
        """One message to the child; False if the channel is closed or full (never blocks)."""
        sock = self.sock
        if sock is None:
            return False
        try:
            sock.send(msg)
            return True
        except (BlockingIOError, InterruptedError, OSError):
            return False

    def _readable(self) -> None:
        sock = self.sock
        if sock is not None:
            serve(sock, 512, self._dispatch, self._eof, self._bad_message)

    def _dispatch(self, msg: bytes) -> None:
        if msg[:1] == READY and self._ready is not None:
            if not self._ready.done():
                self._ready.set_result(decode_json(msg))
        elif self.dispatch is not None:
            self.dispatch(msg)

    def _bad_message(self, msg: bytes) -> None:
        self.stream_errors += 1
        if self.stream_errors < 10:
            log.exception("%s: bad message from its process (%d bytes)", self.name, len(msg))

    def _eof(self) -> None:
        self.detach()
        if self._ready is not None and not self._ready.done():
            self._ready.set_result({"error": f"the {self.name} process exited at start-up (see its log above)",
                                    "exited": True})
        self.dead.set()
        if self.on_eof is not None:
            self.on_eof()

    def detach(self) -> None:
        """Stop reading and close our end (the child sees EOF and exits)."""
        sock, self.sock = self.sock, None
        if sock is None:
            return
        if self._reading:
            with contextlib.suppress(RuntimeError, ValueError):
                asyncio.get_running_loop().remove_reader(sock.fileno())
            self._reading = False
        sock.close()

    # ------------------------------------------------------------ the process

    @property
    def pid(self) -> int | None:
        return self.proc.pid if self.proc is not None else None

    @property
    def returncode(self) -> int | None:
        """Its exit code once it has exited (None while it runs)."""
        return self.proc.poll() if self.proc is not None else None

    def running(self) -> bool:
        return self.proc is not None and self.proc.poll() is None

    def kill(self) -> None:
        """Close the channel and SIGKILL the child (blocks up to 2 s for it to go)."""
        self.detach()
        stop_process(self.proc, 0.0, None)

    async def wait_exit(self) -> int | None:
        """Its exit code, once the channel closed and the process exited."""
        await self.dead.wait()
        proc = self.proc
        return await asyncio.to_thread(proc.wait) if proc is not None else None

    async def close(self, timeout_s: float = 2.0) -> None:
        """Close the channel (the child exits on its EOF), wait `timeout_s`, kill if it must."""
        self.detach()
        proc = self.proc
        if proc is not None and proc.poll() is None:
            await asyncio.to_thread(stop_process, proc, timeout_s, None)

    def close_blocking(self, timeout_s: float = 5.0) -> None:
        """`close` for a caller that cannot await."""
        self.detach()
        stop_process(self.proc, timeout_s, None)


# ------------------------------------------------------------------ helpers: the child's side


def read_init(chan: socket.socket, name: str, timeout_s: float = 10.0) -> dict[str, Any]:
    """The INIT message, first on the channel (SystemExit(0) if the parent is already gone)."""
    chan.setblocking(True)
    chan.settimeout(timeout_s)
    try:
        msg = chan.recv(MAX_MESSAGE)
    except TimeoutError:
        raise SystemExit(f"{name}: no init message within {timeout_s:g} s") from None
    finally:
        chan.settimeout(None)
        chan.setblocking(False)
    if not msg:
        raise SystemExit(0)  # the parent went before it said anything
    if msg[:1] != INIT:
        raise SystemExit(f"{name}: expected the init message, got tag {msg[:1]!r}")
    try:
        return decode_json(msg)
    except ValueError as exc:
        raise SystemExit(f"{name}: a bad init message ({exc})") from None


def _send_blocking(chan: socket.socket, msg: bytes) -> None:
    blocking = chan.getblocking()
    chan.setblocking(True)
    try:
        chan.send(msg)
    finally:
        chan.setblocking(blocking)


def helper_ready(chan: socket.socket, info: dict[str, Any], nice: int = 0, who: str = "") -> None:
    """Tell the parent we are ready (`info`: what we bound; our pid is added), after renicing
    by `nice` (negative: woken by a datagram, we run first) and freezing what start-up built
    (`gc.freeze`: never scanned again, so the hot loop's collections stay short)."""
    renice(nice, who)
    gc.collect()
    gc.freeze()
    _send_blocking(chan, encode_json(READY, {"pid": os.getpid(), **info}))


def helper_failed(chan: socket.socket, error: str) -> None:
    """Tell the parent we cannot start (`error`: the reason, as the user should read it)."""
    _send_blocking(chan, encode_json(READY, {"error": error}))


def helper_main(name: str, run: Callable[[socket.socket, dict[str, Any]], int | Awaitable[int]],
                argv: list[str] | None = None, prog: str = "", description: str = "") -> int:
    """A helper process's `main`: parse `--fd`, take signals (SIGINT is the parent's: it closes
    the channel; SIGTERM exits), read the init, die with the parent (and exit if it is already
    gone), set up logging, then `run(channel, init)` (a coroutine function runs in `asyncio.run`),
    which calls `helper_ready` or `helper_failed` and returns the exit code."""
    p = argparse.ArgumentParser(prog=prog or None, description=description or None)
    p.add_argument("--fd", type=int, required=True, help="this process's end of the channel to its parent")
    args = p.parse_args(argv)
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the parent's: it closes the channel

    def _term(_sig: int, _frame: Any) -> None:
        raise SystemExit(0)

    signal.signal(signal.SIGTERM, _term)
    chan = socket.socket(fileno=args.fd)
    try:
        init = read_init(chan, name)
        die_with_parent()
        if os.getppid() != int(init.get("parent", os.getppid())):
            return 0  # the parent died before the guard was set
        logging.basicConfig(level=init.get("log_level", logging.INFO),
                            format=f"%(asctime)s {name} %(levelname)s %(message)s")
        result = run(chan, init)
        if inspect.isawaitable(result):
            async def _await() -> int:
                return await result
            return asyncio.run(_await())
        return result
    finally:
        chan.close()
