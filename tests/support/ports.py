"""Free ports that stay free for the test that asked for them, across pytest-xdist workers.

Binding port 0 and closing the socket hands out a port from the kernel's ephemeral range that
any other process (another xdist worker, a client socket, another engineer's run) may be given
next. Instead the ports here come from a range *below* the ephemeral range (the kernel never
hands those out by itself), and each one is claimed with a POSIX byte-range lock on one shared
lock file (byte N = port N), held for the life of the process that claimed it. Two processes
therefore never get the same port, whatever their xdist worker ids. A port is also checked free
(TCP and UDP bind) before it is handed out, so a service already listening there is skipped.

In one process a port is handed out once; when the range is used up the cursor wraps and the
process reuses its own oldest ports (long finished tests).
"""

from __future__ import annotations

import fcntl
import os
import random
import socket
import tempfile
import threading
from pathlib import Path

__all__ = ["free_udp_port", "free_tcp_port", "free_port", "free_port_block", "free_sitl_instance"]

# below Linux's default ephemeral range (32768-60999) and above the well-known/registered ports
# the product and its peers use by default (1883, 5672, 5760.., 8000, 14550, 15672, 25672 ...)
_LO, _HI = 26000, 32700
_LOCKFILE = Path(tempfile.gettempdir()) / "groundstation-test-ports.lock"
_SITL_LOCK_BASE = 100_000  # bytes 100000 + i: SITL instance i

_mutex = threading.Lock()
_fd: int | None = None
_mine: set[int] = set()  # byte offsets this process holds
_cursor = random.randrange(_LO, _HI)


def _lock_fd() -> int:
    global _fd
    if _fd is None or _pid != os.getpid():
        _reset_after_fork()
    assert _fd is not None
    return _fd


_pid = -1


def _reset_after_fork() -> None:
    # POSIX locks are not inherited by a forked child: start afresh there
    global _fd, _pid, _mine
    _fd = os.open(_LOCKFILE, os.O_RDWR | os.O_CREAT, 0o666)
    try:
        os.chmod(_LOCKFILE, 0o666)
    except OSError:
        pass
    _pid = os.getpid()
    _mine = set()
    _handed.clear()
    _sitl_handed.clear()


def _claim(offset: int) -> bool:
    """Lock byte `offset` for this process (False if another process holds it)."""
    if offset in _mine:
        return True
    try:
        fcntl.lockf(_lock_fd(), fcntl.LOCK_EX | fcntl.LOCK_NB, 1, offset, os.SEEK_SET)
    except OSError:
        return False
    _mine.add(offset)
    return True


def _bindable(port: int, kinds: tuple[int, ...]) -> bool:
    for kind in kinds:
        with socket.socket(socket.AF_INET, kind) as s:
            try:
                s.bind(("127.0.0.1", port))
            except OSError:
                return False
    return True


_handed: set[int] = set()  # ports handed out by this process since the last wrap
_sitl_handed: set[int] = set()


def _next_ports(width: int, kinds: tuple[int, ...]) -> int:
    global _cursor
    with _mutex:
        _lock_fd()
        for _ in range(2 * (_HI - _LO)):
            base = _cursor
            _cursor += width
            if _cursor + width > _HI:
                _cursor = _LO
                _handed.clear()
            block = range(base, base + width)
            if any(p in _handed for p in block):
                continue
            if all(_claim(p) for p in block) and all(_bindable(p, kinds) for p in block):
                _handed.update(block)
                return base
        raise RuntimeError(f"no free port block of {width} in {_LO}-{_HI}")


def free_udp_port() -> int:
    """A UDP port on 127.0.0.1, free now and handed to no other test process."""
    return _next_ports(1, (socket.SOCK_DGRAM, socket.SOCK_STREAM))


def free_tcp_port() -> int:
    """A TCP port on 127.0.0.1, free now and handed to no other test process."""
    return _next_ports(1, (socket.SOCK_STREAM, socket.SOCK_DGRAM))


free_port = free_tcp_port  # the name tests/brokers.py used


def free_port_block(width: int) -> int:
    """The first of `width` consecutive ports (TCP and UDP) free and claimed for this process."""
    return _next_ports(width, (socket.SOCK_STREAM, socket.SOCK_DGRAM))


def free_sitl_instance(lo: int = 1, hi: int = 99) -> int:
    """An ArduCopter SITL instance number (`-I`) no other test process holds and whose ports
    (TCP 5760..5763 + 10 i, RC input UDP 5501 + 10 i, JSON physics UDP 9002/9003 + 10 i) are free."""
    with _mutex:
        _lock_fd()
        if all(i in _sitl_handed for i in range(lo, hi)):
            _sitl_handed.clear()
        for i in range(lo, hi):
            if i in _sitl_handed or not _claim(_SITL_LOCK_BASE + i):
                continue
            tcp_ok = all(_bindable(5760 + 10 * i + k, (socket.SOCK_STREAM,)) for k in range(4))
            udp_ok = all(_bindable(p, (socket.SOCK_DGRAM,)) for p in (5501 + 10 * i, 9002 + 10 * i, 9003 + 10 * i))
            if tcp_ok and udp_ok:
                _sitl_handed.add(i)
                return i
        raise RuntimeError(f"no free SITL instance in {lo}..{hi - 1}")
