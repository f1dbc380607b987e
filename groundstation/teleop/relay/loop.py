"""The relay process: the AC1 leader -> LiCAS A1 relay's loop (its gates: `relay.py`).

Run by the main process as `python -m groundstation.teleop.relay --fd N`, its settings in the
channel's init message (the helper kit, `devices/process.py`; see `groundstation/teleop/service.py`),
so that nothing else in the product (the 3D view, the dashboard, the recorder, MAVLink) can stall
it. It binds the leader and feedback UDP ports itself (they die with it), reports the real ports
to main, and then runs one blocking `selectors` loop: no asyncio, no bus, no threads. Data flow (docs/teleop.md):

    leader UDP (ECI mode 1) -> validate -> source gate -> map -> joint limits -> speed limit
        -> send to LiCAS (ECI mode 1) -> then, rate-limited, the samples to main (channel.py)
    LiCAS feedback UDP -> decode -> latest pose (for aligning) -> main (feedback_publish_hz)
    timers: keep-alive (op-code 0, 2 Hz), aligning ticks, leader silence (hold), feedback lost
        (hold), main's heartbeat (hold), status to main
    main -> relay: enable, disable, estop, op-codes, virtual leader samples, heartbeats, the token
    the command port (TCP, HTTP/1.1, command_port.py): estop, enable, disable, straight from
        the dashboard or a script, not through main

States:

    disabled --enable--> aligning --(within tolerance)--> tracking
    tracking/aligning --(leader silent > hold_timeout_s)--> hold --(leader back)--> aligning
    tracking --(no feedback for feedback_max_age_s)--> hold --(feedback back, leader)--> aligning
    tracking/aligning/hold --(main silent > main_watchdog_s)--> hold, until a new enable
    any --estop--> estop (nothing is sent) --enable--> aligning
    any --disable--> disabled

Main gone (EOF on the channel): hold, stop everything and exit (the ports are freed; LiCAS,
no longer kept alive, stops itself 1.5 s later). PR_SET_PDEATHSIG is a second guard
(`helper_main`).
"""

from __future__ import annotations

import logging
import selectors
import socket
import time
from typing import Any

from groundstation.core.config import split_hostport
from groundstation.devices.process import helper_failed, helper_ready
from groundstation.devices.udp import bind_udp, open_sender
from groundstation.teleop import channel as ch
from groundstation.teleop.relay.command_port import CommandPort, listen
from groundstation.teleop.relay.relay import Relay
from groundstation.teleop.settings import settings_from_dict

log = logging.getLogger("groundstation.teleop.relay")


# ------------------------------------------------------------------ the process


def _bind(value: str, name: str, port: int | None) -> socket.socket:
    host, cfg_port = split_hostport(value, name)
    p = cfg_port if port is None else port
    try:
        return bind_udp((host, p))
    except OSError as exc:
        raise RuntimeError(
            f"{name}: cannot listen on UDP {host}:{p} ({exc.strerror}); another groundstation "
            f"may be running: stop it or pick another address with --{name.replace('_', '-')}"
        ) from None


def _listen(cmd: dict[str, Any] | None, port: int | None) -> socket.socket | None:
    """The command port's listener (None: `[teleop] command_http = "off"`)."""
    if not cmd:
        return None
    host, p = str(cmd["host"]), int(cmd["port"]) if port is None else port
    try:
        return listen(host.strip("[]"), p)
    except OSError as exc:
        raise RuntimeError(
            f"teleop command port: cannot listen on TCP {host}:{p} ({exc.strerror}); pick another with "
            "--teleop-http HOST:PORT or [teleop] command_http (\"off\": none)") from None


def licas_hosts(value: str) -> frozenset[str]:
    """The addresses LiCAS feedback may come from: the host of `--licas` (where the references
    go), resolved once at start-up; an unspecified host (0.0.0.0) is this machine's loopback."""
    host, _ = split_hostport(value, "licas")
    host = host.strip("[]")
    try:
        infos = socket.getaddrinfo(host, None, type=socket.SOCK_DGRAM)
    except OSError as exc:
        raise RuntimeError(f"licas: cannot resolve {host!r} ({exc}): the LiCAS feedback source is unknown") from None
    addrs = {str(info[4][0]) for info in infos} | {host}
    if host in ("0.0.0.0", "::", ""):  # "any": the references go to this machine
        addrs |= {"127.0.0.1", "::1"}
    return frozenset(addrs | {a.removeprefix("::ffff:") for a in addrs})


def _order(event: tuple[selectors.SelectorKey, int]) -> int:
    data = event[0].data
    return data if isinstance(data, int) else 0  # the command port with main's channel, first


def serve(relay: Relay, chan: socket.socket, leader: socket.socket, feedback: socket.socket,
          port: CommandPort | None = None) -> None:
    """The relay's loop: block in `select` until a datagram, a command or a deadline."""
    sel = selectors.DefaultSelector()
    sel.register(chan, selectors.EVENT_READ, 0)
    sel.register(leader, selectors.EVENT_READ, 1)
    sel.register(feedback, selectors.EVENT_READ, 2)
    if port is not None:
        port.register(sel)  # its listener and connections carry the CommandPort as their data
    lrecv, frecv = leader.recvfrom, feedback.recvfrom
    on_leader, on_feedback = relay.on_leader_datagram, relay.on_feedback_datagram
    try:
        while not relay.exit:
            now = time.monotonic()
            timeout = relay.next_deadline(now) - now
            events = sel.select(timeout if timeout > 0 else 0)
            if len(events) > 1:
                events.sort(key=_order)
            for key, mask in events:  # commands first (an e-stop must not wait for a batch)
                which = key.data
                if not isinstance(which, int):
                    try:
                        which.on_event(key, mask)
                    except Exception:  # a client must not take the relay down
                        log.exception("teleop relay: the command port failed on a request")
                    continue
                if which == 0:
                    for msg in ch.receive(chan, 256):
                        if not msg:
                            relay.main_gone()
                            return
                        relay.on_main_message(msg, time.monotonic())
                        if relay.exit:  # main's orderly "stop"
                            return
                else:
                    recv, handler = (lrecv, on_leader) if which == 1 else (frecv, on_feedback)
                    for _ in range(256):  # drain the queue per wake-up (a backlog clears at once)
                        try:
                            data, addr = recv(65536)
                        except (BlockingIOError, InterruptedError):
                            break
                        except OSError:  # ICMP errors surface here: the peer is not there
                            break
                        try:
                            handler(data, addr)
                        except Exception:  # bad input must not take the relay down
                            log.exception("teleop relay: handler failed on %d bytes", len(data))
            now = time.monotonic()
            relay.timers(now)
            if port is not None:
                port.sweep(now)
            relay.flush_status()
    finally:
        if port is not None:
            port.close()
        sel.close()


def run(chan: socket.socket, init: dict[str, Any]) -> int:
    """Bind the relay's ports, report them (`helper_ready`), and serve until main goes."""
    socks: list[socket.socket] = []
    try:
        settings = settings_from_dict(init["settings"])
        ports = init.get("ports") or {}
        leader = _bind(init["leader"], "leader", ports.get("leader"))
        socks.append(leader)
        feedback = _bind(init["licas_feedback"], "licas_feedback", ports.get("feedback"))
        socks.append(feedback)
        feedback_from = licas_hosts(init["licas"])
        ref_sock = open_sender(split_hostport(init["licas"], "licas"))
        socks.append(ref_sock)
        op_sock = open_sender(split_hostport(init["licas_keepalive"], "licas_keepalive"))
        socks.append(op_sock)
        listener = _listen(init.get("command"), ports.get("command"))
        if listener is not None:
            socks.append(listener)
    except Exception as exc:
        helper_failed(chan, str(exc))
        for s in socks:
            s.close()
        return 2
    relay = Relay(settings, ref_sock, op_sock, chan, reason=str(init.get("reason", "")), feedback_from=feedback_from)
    port = None
    if listener is not None:
        port = CommandPort(listener, relay.port_command, relay.port_command_done, lambda: (relay.state, relay.reason),
                           bool(init["command"]["token_required"]))
        relay.command_port = port
    # when a datagram wakes the relay, it runs before the rest (relay_nice)
    helper_ready(chan, {"leader": leader.getsockname()[1], "feedback": feedback.getsockname()[1],
                        "command": port.port if port is not None else None}, settings.relay_nice, "teleop relay")
    try:
        serve(relay, chan, leader, feedback, port)
    finally:
        for s in socks:
            s.close()
    return 0
