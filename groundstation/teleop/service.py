"""LiCAS teleoperation, the main process's side: the relay process, its proxy and its samples.

The relay itself (validation, source lock, joint limits, 6 rad/s, aligning, hold, e-stop,
keep-alive, op-codes) runs in its own process, `groundstation/teleop/relay/`, so that nothing
in this process can stall it. This module:

- starts it (`python -m groundstation.teleop.relay`) with one end of a socketpair
  (`channel.py`), waits for the ports it bound, and supervises it (`teleop.relay`): if it dies,
  the alarm `teleop.relay_down` is raised at once, teleop shows `disabled` with the reason, and
  the supervisor starts a new relay, which starts `disabled`;
- heartbeats it (`teleop.heartbeat`, `heartbeat_hz`): a main that stops heartbeating for
  `main_watchdog_s` puts the relay in hold, and a main that dies makes it exit;
- answers `cmd/teleop`, `cmd/licas/opcode` and `cmd/teleop/virtual_leader` by forwarding them;
- publishes what the relay reports: `teleop/leader`, `teleop/reference` (at most `bus_rate_hz`),
  `licas/feedback` (`feedback_publish_hz`), `teleop/state`, the `leader` and `licas` links,
  the relay's alarms, and the `teleop_stats` section (with every sample dropped on the way).

`status` is the relay's last `RelayStatus` (`channel.py`; `status_hz`, and at once on a state
change), one object: `stats()` and the properties (`state`, `reason`, `counts`, `locked`, ...)
read from it.
"""

from __future__ import annotations

import asyncio
import itertools
import logging
import time
from collections import deque
from collections.abc import Mapping
from dataclasses import replace
from typing import TYPE_CHECKING, Any, Literal

from groundstation.core.config import ConfigError, split_hostport
from groundstation.core.links import LinkMonitor
from groundstation.core.messages import (
    CommandResult,
    FollowerReference,
    LeaderSample,
    LicasFeedback,
    OpcodeCommand,
    TeleopCommand,
    TeleopState,
)
from groundstation.devices.licas.codec import (
    OPCODE_TERMINATE,
    LicasDecodeError,
    decode_feedback,
)
from groundstation.devices.process import Helper, HelperStartError
from groundstation.devices.urls import is_loopback
from groundstation.teleop import channel as ch
from groundstation.teleop.settings import TeleopSettings, settings_to_dict

if TYPE_CHECKING:
    from groundstation.core.station import Station

log = logging.getLogger(__name__)

VIRTUAL = "virtual"
ResultStatus = Literal["accepted", "refused", "timeout", "unavailable", "invalid"]
MODE_JOINT_POSITION = 1


_STATUSES: dict[Any, ResultStatus] = {s: s for s in ("accepted", "refused", "timeout", "unavailable", "invalid")}


class RelayDied(RuntimeError):
    """The relay process exited without being asked to (the supervisor restarts it)."""


class RelayLinkMonitor(LinkMonitor):
    """A link monitor fed with the relay's counters (it sees the datagrams, main does not)."""

    def __init__(self, name: str, timeout_s: float) -> None:
        super().__init__(name, timeout_s)
        self._hist: deque[tuple[float, int]] = deque(maxlen=64)

    def update(self, rx: int, rejected: int, last_rx: float | None, now: float) -> None:
        if rx < self.rx_count:  # a new relay counts from 0
            self._hist.clear()
        self.rx_count, self.rejected = rx, rejected
        if last_rx is not None:
            self.last_rx = last_rx
        self._hist.append((now, rx))

    def rate_hz(self, now: float | None = None, window_s: float = 2.0) -> float:
        now = time.monotonic() if now is None else now
        old = [(t, n) for t, n in self._hist if now - t <= window_s]
        if len(old) < 2 or old[-1][0] <= old[0][0]:
            return 0.0
        return (old[-1][1] - old[0][1]) / (old[-1][0] - old[0][0])


class Teleop:
    """The teleoperation service of one ground station (the relay process's proxy).

    Args:
        gs: the ground station (config, bus, alarms, links, supervisor).
        settings: the `[teleop]` table.
    """

    def __init__(self, gs: Station, settings: TeleopSettings) -> None:
        self.gs = gs
        self.bus = gs.bus
        self.s = settings
        # the relay's state as of its last status (one object: the API reads from it)
        self.status = ch.RelayStatus(play=1.0 / settings.align_rate_hz)
        self._ref_t_mono = 0.0  # the last reference main got (its monotonic send time)
        self.stream_errors = 0  # undecodable messages from the relay
        self._published: tuple[Any, ...] | None = None
        # links
        self.leader_link = RelayLinkMonitor("leader", settings.leader_timeout_s)
        self.licas_link = RelayLinkMonitor("licas", settings.licas_timeout_s)
        gs.links.add(self.leader_link)
        gs.links.add(self.licas_link)
        # the relay process (the helper kit: devices/process.py)
        self.relay = Helper("groundstation.teleop.relay", "relay", dispatch=self._dispatch,
                            on_eof=self._on_relay_eof)
        self.relay_pid: int | None = None
        self.relay_starts = 0
        self.relay_alive = False
        self._closing = False
        self._ids = itertools.count(1)
        self._waiting: dict[int, asyncio.Future[dict[str, Any]]] = {}
        self.leader_port: int | None = None
        self.feedback_port: int | None = None
        self.command_port: int | None = None  # the relay's own HTTP command port (command_port.py)
        self._access_sent: tuple[Any, ...] | None = None
        self.cmd_latency_ms: deque[float] = deque(maxlen=1000)  # main -> relay -> main, per command
        self.cmd_to_relay_ms: deque[float] = deque(maxlen=1000)  # main's send -> the relay applies it
        self._status_rx = time.monotonic()  # the relay's last status (`teleop.relay_stalled`)
        self.stalls = 0
        self._check_exposure()
        # start it now: a busy port is an error at start-up, and the real ports are known
        self._spawn_sync()

    # ------------------------------------------------------------ the relay process

    def _init(self, reason: str) -> dict[str, Any]:
        """The relay's init message (on the channel: the settings, endpoints, the ports to bind)."""
        cfg = self.gs.config
        self.relay_starts += 1
        self._access_sent = None  # a new relay gets the token and the API's port again
        return {"settings": settings_to_dict(self.s), "leader": cfg.leader,
                "licas_feedback": cfg.licas_feedback, "licas": cfg.licas,
                "licas_keepalive": cfg.licas_keepalive, "reason": reason,
                "ports": ({"leader": self.leader_port, "feedback": self.feedback_port,
                           "command": self.command_port}
                          if self.leader_port is not None else None),
                "command": self._command_endpoint()}

    def _check_exposure(self) -> None:
        """Refuse to start with a port that lets anyone on the network drive the arms: the leader
        port off loopback without `[teleop] leader_allow`, the command port off loopback without
        the token (docs/security.md "Teleoperation")."""
        cfg = self.gs.config
        host, _ = split_hostport(cfg.leader, "leader")
        if not is_loopback(host.strip("[]")) and not self.s.leader_allow:
            raise ConfigError(
                f"leader: {cfg.leader} is not a loopback address and [teleop] leader_allow is empty; "
                "anyone on the network could drive the arms. Set [teleop] leader_allow = "
                "[\"HOST\" or \"HOST:PORT\"] (the AC1 leader's address), or bind to 127.0.0.1")
        cmd = self._command_endpoint()
        if cmd is not None and not is_loopback(str(cmd["host"]).strip("[]")) and not cfg.token:
            raise ConfigError(
                f"teleop command port: {cmd['host']}:{cmd['port']} is not a loopback address and no token "
                "is configured; anyone on the network could enable or stop the arms. Set --token-file FILE "
                "or GROUNDSTATION_TOKEN, bind it to 127.0.0.1 (--teleop-http 127.0.0.1:PORT), or turn "
                "it off ([teleop] command_http = \"off\")")

    def _command_endpoint(self) -> dict[str, Any] | None:
        """Where the relay's command port listens (`[teleop] command_http`), or None ("off")."""
        value = self.s.command_http
        if value == "off":
            return None
        if value:
            host, port = split_hostport(value, "command_http")
        else:  # the API's host, a free port
            host, port = split_hostport(self.gs.config.http, "http")[0], 0
        return {"host": host, "port": port, "token_required": bool(self.gs.config.token)}

    def _send_access(self) -> None:
        """The token and the API's real port to the relay's command port (once the API listens)."""
        access = (self.gs.config.token, self.gs.http_port, self.gs.config.http_is_loopback)
        if self.command_port is None or access == self._access_sent or self.gs.http_port is None:
            return
        if self._send(ch.encode_json(ch.CMD, {"op": "auth", "id": 0, "token": access[0],
                                              "http_port": access[1], "http_loopback": access[2]})):
            self._access_sent = access

    def _spawn_sync(self) -> None:
        """Start the first relay and wait (blocking, at start-up only) for its ports."""
        try:
            # from the loop's thread: PR_SET_PDEATHSIG fires when the *thread* that forked exits
            info = self.relay.start_blocking(self._init(""), self.s.relay_start_timeout_s)
        except HelperStartError as exc:
            if exc.kind == "timeout":
                raise ConfigError(f"teleop: the relay process did not start within "
                                  f"{self.s.relay_start_timeout_s:g} s ([teleop] relay_start_timeout_s)") from None
            raise ConfigError(f"teleop: {exc}" if exc.kind == "exited" else str(exc)) from None
        self.relay.attach()
        self._started(info)
        self._publish_state()

    async def _spawn(self, reason: str) -> None:
        try:
            info = await self.relay.start(self._init(reason), self.s.relay_start_timeout_s)
        except HelperStartError as exc:
            raise RelayDied(str(exc)) from None
        self._started(info)

    def _started(self, info: dict[str, Any]) -> None:
        self.leader_port = int(info["leader"])
        self.feedback_port = int(info["feedback"])
        self.relay_pid = int(info["pid"])
        self.relay_alive = True
        self._status_rx = time.monotonic()
        cmd = info.get("command")
        self.command_port = int(cmd) if cmd is not None else None
        endpoint = self._command_endpoint()
        if self.command_port is not None and endpoint is not None:
            host = str(endpoint["host"])
            shown = "127.0.0.1" if host in ("0.0.0.0", "") else (f"[{host}]" if ":" in host else host)
            self.gs.urls["teleop_commands"] = f"http://{shown}:{self.command_port}/api/teleop/command"
        log.info("teleop: relay process %d on leader port %d, feedback port %d%s", self.relay_pid,
                 self.leader_port, self.feedback_port,
                 f", commands on TCP port {self.command_port}" if self.command_port is not None else "")
        self._send_access()

    def _on_relay_eof(self) -> None:
        """The relay's end closed: it died (or was stopped by `close`)."""
        was_alive = self.relay_alive
        self.relay_alive = False
        for fut in self._waiting.values():
            if not fut.done():
                fut.set_result({"ok": False, "status": "unavailable", "detail": "the teleop relay process died"})
        self._waiting.clear()
        self.gs.alarms.clear("teleop.relay_stalled")  # dead, not stalled: teleop.relay_down says so
        if self._closing or not was_alive:
            return
        code = self.relay.returncode
        why = f"exit code {code}" if code is not None else "channel closed"
        self.gs.alarms.raise_("teleop.relay_down", "critical", "teleop",
                              f"the teleop relay process died ({why}): restarting it, disabled")
        self.status = replace(self.status, state="disabled", reason=f"relay process died ({why}): restarting")
        self._publish_state()

    async def relay_task(self) -> None:
        """`teleop.relay`: (re)start the relay process, then wait for it to die."""
        if not self.relay_alive:
            code = self.relay.returncode
            await self._spawn(f"relay restarted after a failure (exit code {code})")
            self.gs.alarms.clear("teleop.relay_down")
        code = await self.relay.wait_exit()
        if self._closing:
            return
        raise RelayDied(f"the teleop relay process exited (code {code})")

    async def heartbeat_task(self) -> None:
        """`teleop.heartbeat`: proves this loop alive to the relay's watchdog."""
        period = 1.0 / self.s.heartbeat_hz
        while True:
            self._send(ch.HEARTBEAT)
            self._send_access()  # at the first beat after the API listens (its port may be 0 until then)
            self._check_stall(time.monotonic())
            await asyncio.sleep(period)

    def _check_stall(self, now: float) -> None:
        """A relay alive (its process and channel) but silent: stalled (SIGSTOP, a livelock, a
        machine that starves it). Its statuses come at `status_hz`: none for `relay_stall_s`
        raises `teleop.relay_stalled`; the next status clears it."""
        if not self.relay_alive or self.gs.alarms.is_active("teleop.relay_stalled"):
            return
        age = now - self._status_rx
        if age > self.s.relay_stall_s:
            self.stalls += 1
            self.gs.alarms.raise_("teleop.relay_stalled", "critical", "teleop",
                                  f"the teleop relay process (pid {self.relay_pid}) has sent nothing for "
                                  f"{age * 1000:.0f} ms: it is stalled, its state ({self.state}) is not known; "
                                  "stop the arms at the LiCAS if they move")
            log.error("teleop: the relay process %s has sent no status for %.0f ms", self.relay_pid, age * 1000)

    def _send(self, msg: bytes) -> bool:
        return self.relay_alive and self.relay.send(msg)

    # ------------------------------------------------------------ the relay's messages

    def _dispatch(self, msg: bytes) -> None:
        tag = msg[:1]
        if tag == ch.LEADER_TAG:
            lf = ch.decode_leader(msg)
            self.bus.publish("teleop/leader", LeaderSample(lf.t, lf.source, lf.play, lf.q_left, lf.q_right,
                                                           lf.timestamp))
        elif tag == ch.REF_TAG:
            r = ch.decode_ref(msg)
            self._ref_t_mono = r.t_mono
            self.bus.publish("teleop/reference", FollowerReference(
                r.t, MODE_JOINT_POSITION, r.play, r.q_left, r.q_right, r.clamped))
        elif tag == ch.FEEDBACK_TAG:
            t, data = ch.decode_feedback_message(msg)
            try:
                fb = decode_feedback(data)
            except LicasDecodeError:
                self.stream_errors += 1
                return
            self.bus.publish("licas/feedback", LicasFeedback(
                t, fb.packet_id, fb.p_left, fb.p_right, fb.q_left, fb.q_right, fb.dq_left,
                fb.dq_right, fb.tau_left, fb.tau_right, fb.pwm_left, fb.pwm_right))
        elif tag == ch.STATUS:
            self._on_status(ch.RelayStatus.decode(msg))
        elif tag == ch.ANSWER:
            ans = ch.decode_json(msg)
            fut = self._waiting.pop(int(ans.get("id", 0)), None)
            if fut is not None and not fut.done():
                fut.set_result(ans)
        elif tag == ch.PORT_COMMAND:  # taken on the relay's own port: recorded like an API command
            cmd = ch.decode_json(msg)
            op = cmd.get("op")
            if op in ("enable", "disable", "estop"):
                self.bus.publish("cmd/teleop", TeleopCommand(op, source=str(cmd.get("source", "relay-http"))))
                log.info("teleop: %s on the relay's command port: %s %s", op, cmd.get("status"), cmd.get("detail"))
        else:
            self.stream_errors += 1

    def _on_status(self, st: ch.RelayStatus) -> None:
        now = time.monotonic()
        self._status_rx = now
        if self.gs.alarms.is_active("teleop.relay_stalled"):
            self.gs.alarms.clear("teleop.relay_stalled")
            log.info("teleop: the relay process is reporting again")
        old, self.status = self.status, st
        for link, counters in ((self.leader_link, st.leader_link), (self.licas_link, st.licas_link)):
            rejected = link.rejected
            link.update(counters.rx, counters.rejected, counters.last_rx, now)
            if link.rejected != rejected:  # a rejection shows at once, not at the next link check
                self.bus.publish(f"link/{link.name}", link.health(now))
        for alarm_id in old.alarms.keys() - st.alarms.keys():
            self.gs.alarms.clear(alarm_id)
        for alarm_id, (severity, text) in st.alarms.items():
            self.gs.alarms.raise_(alarm_id, severity, "teleop", text)
        self._publish_state()

    # the relay's state, as of its last status
    @property
    def state(self) -> ch.State:
        return self.status.state

    @property
    def reason(self) -> str:
        return self.status.reason

    @property
    def selected(self) -> str:
        return self.status.selected

    @property
    def locked(self) -> tuple[str, int] | None:
        return self.status.locked

    @property
    def counts(self) -> Mapping[str, int]:
        return self.status.counts

    @property
    def rejected(self) -> Mapping[str, int]:
        return self.status.rejected

    @property
    def feedback_rejected(self) -> Mapping[str, int]:
        return self.status.feedback_rejected

    @property
    def period_s(self) -> float | None:
        return self.status.period_s

    @property
    def align_progress(self) -> float:
        return self.status.align_progress

    @property
    def last_rx(self) -> float | None:
        """When the relay last took a leader sample (monotonic)."""
        return self.status.last_rx

    @property
    def last_sent_t(self) -> float:
        """When the relay last sent a reference (monotonic): its last status, or a later sample."""
        return max(self._ref_t_mono, self.status.last_sent_t)

    def _publish_state(self) -> None:
        st = self.status
        source = VIRTUAL if st.selected == VIRTUAL else st.locked_text
        key = (st.state, st.reason, source, round(st.align_progress, 2))
        if key == self._published:
            return
        self._published = key
        self.bus.publish("teleop/state", TeleopState(time.time(), st.state, st.reason, source, st.align_progress))

    # ------------------------------------------------------------ requests

    async def _request(self, op: str, timeout_s: float = 2.0, **kw: Any) -> CommandResult:
        if not self.relay_alive:
            return CommandResult(False, "unavailable", "the teleop relay process is down (restarting)")
        mid = next(self._ids)
        fut: asyncio.Future[dict[str, Any]] = asyncio.get_running_loop().create_future()
        self._waiting[mid] = fut
        t0 = time.perf_counter()
        try:
            msg = ch.encode_json(ch.CMD, {"op": op, "id": mid, "t_mono": time.monotonic(), **kw})
        except (TypeError, ValueError):  # not JSON: the relay would refuse it anyway
            self._waiting.pop(mid, None)
            return CommandResult(False, "invalid", f"teleop {op!r}: the values are not numbers")
        if not self._send(msg):
            self._waiting.pop(mid, None)
            return CommandResult(False, "unavailable", "the teleop relay process does not take commands")
        try:
            ans = await asyncio.wait_for(fut, timeout_s)
        except TimeoutError:
            self._waiting.pop(mid, None)
            return CommandResult(False, "timeout", f"the teleop relay did not answer {op!r} within {timeout_s:g} s")
        self.cmd_latency_ms.append((time.perf_counter() - t0) * 1e3)
        if isinstance(ans.get("rx_delay_ms"), float):
            self.cmd_to_relay_ms.append(ans["rx_delay_ms"])
        return CommandResult(bool(ans.get("ok")), _STATUSES.get(ans.get("status"), "invalid"),
                             str(ans.get("detail", "")), data=ans.get("data") or {})

    async def on_teleop_command(self, cmd: TeleopCommand) -> CommandResult:
        """`cmd/teleop`: enable (source "virtual" selects the virtual leader), disable, estop,
        release (the leader source lock)."""
        action = getattr(cmd, "action", None)
        if action not in ("enable", "disable", "estop", "release"):
            return CommandResult(False, "invalid", f"unknown teleop action {action!r}")
        return await self._request(action, source=str(cmd.source))

    async def on_virtual_leader(self, sample: LeaderSample) -> CommandResult:
        """`cmd/teleop/virtual_leader`: a dashboard sample through the same relay and gates
        (the route checks the values; the relay checks them again, and whether it is selected)."""
        try:
            q = [*sample.q_left, *sample.q_right]
        except TypeError:
            q = []  # the relay refuses it, with its reason
        return await self._request("virtual", q=q)

    async def on_opcode(self, cmd: OpcodeCommand) -> CommandResult:
        """`cmd/licas/opcode`: terminate (-1) needs confirm and is sent 3 times 100 ms apart (the
        relay checks the code)."""
        code = getattr(cmd, "code", None)
        if code == OPCODE_TERMINATE and not cmd.confirm:
            return CommandResult(False, "refused", "terminate (-1) stops the LiCAS control program; "
                                 "send it again with confirm=true")
        timeout = 2.0 + self.s.opcode_repeat * self.s.opcode_repeat_interval_s
        res = await self._request("opcode", timeout, code=code)
        if res.ok and code == OPCODE_TERMINATE:
            self.gs.alarms.event("teleop.terminated", "warning", "teleop",
                                 "LiCAS control program terminated by the operator")
        return res

    # ------------------------------------------------------------ read-outs

    def feedback_fresh(self, now: float | None = None) -> bool:
        now = time.monotonic() if now is None else now
        t = self.status.follower_t
        return t is not None and now - t <= self.s.feedback_max_age_s

    def play_time(self) -> float:
        """playTime sent with references: the configured override, else the leader's period."""
        play = self.status.play
        return play if play is not None else 1.0 / self.s.align_rate_hz

    def stats(self) -> dict[str, Any]:
        """The `teleop_stats` section of `/api/state`."""
        now = time.monotonic()
        lat = sorted(self.cmd_latency_ms)
        one_way = sorted(self.cmd_to_relay_ms)
        st = self.status
        return {
            "state": st.state,
            "selected": st.selected,
            "locked": st.locked_text,
            "period_s": st.period_s,
            "play_time_s": self.play_time(),
            "leader_rejected": dict(st.rejected),
            "feedback_rejected": dict(st.feedback_rejected),
            "feedback_age_s": None if st.follower_t is None else now - st.follower_t,
            "ports": {"leader": self.leader_port, "feedback": self.feedback_port, "command": self.command_port},
            "command_port": dict(st.command_port) if st.command_port is not None else None,
            **st.counts,
            "dropped_to_consumers": dict(st.dropped),
            "relay": {"pid": self.relay_pid, "alive": self.relay_alive, "starts": self.relay_starts,
                      "status_age_s": now - self._status_rx if self.relay_alive else None,
                      "stalls": self.stalls,
                      "stream_errors": self.stream_errors + self.relay.stream_errors,
                      "command_ms_p99": lat[int(0.99 * (len(lat) - 1))] if lat else None,
                      "command_to_relay_ms_p99": one_way[int(0.99 * (len(one_way) - 1))] if one_way else None,
                      "command_to_relay_ms_max": one_way[-1] if one_way else None},
        }

    async def close(self) -> None:
        """Stop the relay: ask it, close the channel (EOF: it exits), wait, kill if it must."""
        self._closing = True
        self._send(ch.encode_json(ch.CMD, {"op": "stop", "id": 0}))
        await self.relay.close(1.0)
