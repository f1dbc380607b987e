"""The vehicle service: the MAVLink link to the autopilot, forwarding, and vehicle commands.

- Finds the vehicle from the autopilot's heartbeat only (a companion computer's or another
  GCS's heartbeat is never taken for it) and locks on its sysid/compid.
- Publishes its telemetry on the bus, converted from NED/FRD to ENU/FLU (docs/frames.md) here
  and nowhere else; raw bytes go to `mavlink/raw` for the recorder.
- Sends the GCS heartbeat (system id 254 by default, so QGroundControl and MAVProxy at 255 can
  sit beside it), asks for stream rates on every (re)connection, and answers the
  `cmd/vehicle/*` requests with `CommandResult`s confirmed by the COMMAND_ACK addressed to our
  system and component (another GCS's acks never complete ours).
- Raises `mavlink.sysid_conflict` when another GCS uses our system id, and `mavlink.serial`
  while a serial autopilot link is unplugged (the transport reopens it).
- With a signing key, signs what it sends and drops (counts) unsigned messages (docs/interfaces.md).
- Forwards every byte from the vehicle to each `--mavlink-out` output in the datagram callback,
  before any decoding, and every byte from the outputs to the vehicle, so a QGroundControl
  beside us keeps working. A rate an output asked for is never overridden by ours.

Settings are the `[mavlink]` config table (`MavlinkSettings`).
"""

from __future__ import annotations

import asyncio
import logging
import math
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Annotated, Any, Literal

from pydantic import BeforeValidator, Field

from groundstation.core.config import ConfigError
from groundstation.core.links import LinkMonitor
from groundstation.core.messages import (
    ArmCommand,
    Attitude,
    Battery,
    CommandResult,
    EkfStatus,
    GlobalPosition,
    GotoCommand,
    GpsRaw,
    Heartbeat,
    LocalPosition,
    MavlinkRaw,
    RadioStatus,
    SensorHealth,
    SetModeCommand,
    StatusText,
    VfrHud,
    VisionPoseCommand,
)
from groundstation.devices.frames import (
    attitude_flu_to_frd,
    attitude_frd_to_flu,
    enu_to_ned,
    ned_to_enu,
    quat_normalize,
    quat_to_euler,
    rates_frd_to_flu,
)
from groundstation.devices.mavlink.link import (
    GCS_COMPID,
    GCS_SYSID,
    NOT_A_VEHICLE,
    MavlinkLink,
    load_signing_key,
    mavlink,
    mode_name,
    mode_number,
    mode_table,
)
from groundstation.devices.mavlink.statustext import StatusTextAssembler
from groundstation.devices.mavlink.transport import pin_state, transport_state
from groundstation.devices.tables import Positive
from groundstation.vehicle.forwarder_link import ForwarderProcess
from groundstation.vehicle.params import ParamCache
from groundstation.vehicle.redundant import RedundantLinks, everywhere_class
from groundstation.vehicle.timesync import BootClock

if TYPE_CHECKING:
    from groundstation.core.station import Station

log = logging.getLogger(__name__)

DEFAULT_STREAM_RATES: dict[str, float] = {
    "ATTITUDE": 50.0,
    "LOCAL_POSITION_NED": 20.0,
    "GLOBAL_POSITION_INT": 5.0,
    "SYS_STATUS": 2.0,
    "BATTERY_STATUS": 2.0,
    "EKF_STATUS_REPORT": 2.0,  # the estimator's health (top bar)
    "GPS_RAW_INT": 2.0,  # fix and satellites (top bar)
    "VFR_HUD": 4.0,  # ground speed and climb (the pilot's instrument row)
}


# REQUEST_DATA_STREAM stream ids -> the messages ArduPilot puts in them (of those we ask for).
DATA_STREAM_MESSAGES: dict[int, tuple[str, ...]] = {
    mavlink.MAV_DATA_STREAM_ALL: tuple(DEFAULT_STREAM_RATES),
    mavlink.MAV_DATA_STREAM_EXTENDED_STATUS: ("SYS_STATUS", "GPS_RAW_INT"),
    mavlink.MAV_DATA_STREAM_POSITION: ("GLOBAL_POSITION_INT", "LOCAL_POSITION_NED"),
    mavlink.MAV_DATA_STREAM_EXTRA1: ("ATTITUDE",),
    mavlink.MAV_DATA_STREAM_EXTRA2: ("VFR_HUD",),
    mavlink.MAV_DATA_STREAM_EXTRA3: ("BATTERY_STATUS", "EKF_STATUS_REPORT"),
}


FOREIGN_QUIET_S = 10.0  # mavlink.foreign_source clears after this long without a refused datagram


def _addr(a: Any) -> str:
    return f"{a[0]}:{a[1]}" if isinstance(a, list | tuple) and len(a) >= 2 else "nobody"


FORCE_MAGIC = 21196.0  # COMPONENT_ARM_DISARM param2: arm/disarm regardless of checks

# Sane bounds for a GUIDED target in the lab frame (ENU m): a typo must not send the aircraft away.
GOTO_MAX_XY_M = 500.0
GOTO_MIN_Z_M = -10.0
GOTO_MAX_Z_M = 120.0


def _check_rates(rates: Any) -> Any:
    """`[mavlink].stream_rates`: MAVLink message names -> Hz, with the fix in the error."""
    if not isinstance(rates, dict):
        raise ValueError(f"expected a table of message names and rates, got {rates!r}")
    known = {cls.msgname for cls in mavlink.mavlink_map.values()}
    for name, rate in rates.items():
        if name not in known:
            raise ValueError(f"{name!r} is not a MAVLink message name; "
                             "use names like ATTITUDE or LOCAL_POSITION_NED")
        if isinstance(rate, bool) or not isinstance(rate, int | float) or not math.isfinite(rate) \
                or rate > 1000:
            raise ValueError(f"{name}: {rate!r} is not a rate in Hz "
                             "(a number up to 1000; 0 = the autopilot's default, -1 = off)")
    return rates


StreamRates = Annotated[dict[str, float], BeforeValidator(_check_rates)]


@dataclass
class MavlinkSettings:
    """The `[mavlink]` config table.

    Args:
        sysid: our GCS system id; 254, distinct from QGroundControl's and MAVProxy's 255 and
            MAVSDK's 245 (docs/qgc-mavproxy.md).
        compid: our component id (190, MAV_COMP_ID_MISSIONPLANNER, as GCSs use).
        heartbeat_hz: rate of our GCS heartbeat.
        link_timeout_s: the vehicle is lost after this long without an autopilot heartbeat.
        ack_timeout_s: how long one attempt of a command waits for its COMMAND_ACK.
        retries: attempts per command (the confirmation field counts them).
        mode_confirm_s: how long the heartbeat may take to show a new mode or arming state.
        stream_rates: message name -> rate we ask for, Hz (0 = the autopilot's default, -1 = off).
        reply: udpin only: reply to the "last" sender or to "all" peers heard. Either way only
            a sender that proved itself the vehicle (devices/mavlink/transport.py: a valid frame
            with its sysid, signed when signing is on) is heard and answered.
        signing_key_file: MAVLink 2 signing key file (32 bytes, 64 hex digits, or a passphrase as
            in MAVProxy's `signing setup`); "" = no signing.
        signing_link_id: our link id in the signatures we send (0..255).
        require_signing: also refuse (count, never forward) unsigned frames from the
            `--mavlink-out` outputs; needs `signing_key_file`. The vehicle's unsigned frames are
            refused as soon as a key is set.
        forwarder: with `--mavlink-out`, where the forwarding runs: "process" (its own process,
            `forwarder.py`, so nothing on the main loop delays a GCS beside us) or "inline" (on
            the main loop, one process less).
        forwarder_nice: added to the forwarder process's niceness (-20..19; negative: when a
            datagram wakes it, it runs before the rest; needs root or CAP_SYS_NICE, else a log
            line and no change). -5: after the teleop relay (-10), before everything else.
    """

    sysid: Annotated[int, Field(ge=1, le=255)] = GCS_SYSID  # 254: not QGC's/MAVProxy's 255 nor MAVSDK's 245
    compid: Annotated[int, Field(ge=0, le=255)] = GCS_COMPID  # MAV_COMP_ID_MISSIONPLANNER, what GCSs use
    heartbeat_hz: Positive = 1.0
    link_timeout_s: Positive = 3.0  # lost after this long without an autopilot heartbeat
    ack_timeout_s: Positive = 1.0
    retries: Annotated[int, Field(ge=1)] = 3  # attempts per command (confirmation 0, 1, 2)
    mode_confirm_s: Positive = 2.0  # how long the heartbeat may take to show a new mode
    stream_rates: StreamRates = field(default_factory=lambda: dict(DEFAULT_STREAM_RATES))
    reply: Literal["last", "all"] = "last"  # udpin: reply to the "last" sender or "all" peers heard
    # MAVLink 2 signing: a file with the 32-byte key (raw, 64 hex digits, or a passphrase hashed
    # with SHA-256 like MAVProxy's `signing setup`); "" = no signing
    signing_key_file: str = ""
    signing_link_id: Annotated[int, Field(ge=0, le=255)] = 0  # our link id in the signatures we send
    # refuse unsigned frames from the outputs too (the vehicle's are refused once a key is set)
    require_signing: bool = False
    forwarder: Literal["process", "inline"] = "process"  # with --mavlink-out: forwarding's own process
    forwarder_nice: Annotated[int, Field(ge=-20, le=19)] = -5  # added to the forwarder's niceness


def _same_port(url: str, bound: tuple[str, int] | None) -> str:
    """`url` with "any free port" (":0") replaced by the port a previous start bound."""
    if bound is not None and url.endswith(":0"):
        return f"{url[:-1]}{bound[1]}"
    return url


# The SYS_STATUS sensor bits (MAV_SYS_STATUS_SENSOR) and their short names ("GPS", "3D_MAG").
SENSOR_BITS: tuple[int, ...] = tuple(sorted(
    b for b in mavlink.enums["MAV_SYS_STATUS_SENSOR"]
    if b and b & (b - 1) == 0 and b < mavlink.MAV_SYS_STATUS_EXTENSION_USED))


def sensor_name(bit: int) -> str:
    e = mavlink.enums["MAV_SYS_STATUS_SENSOR"].get(bit)
    if e is None:
        return f"SENSOR_{bit:#x}"
    return e.name.removeprefix("MAV_SYS_STATUS_SENSOR_").removeprefix("MAV_SYS_STATUS_")


EKF_NEEDED = mavlink.EKF_ATTITUDE | mavlink.EKF_VELOCITY_HORIZ
EKF_POSITION = mavlink.EKF_POS_HORIZ_ABS | mavlink.EKF_POS_HORIZ_REL
EKF_BAD = mavlink.EKF_CONST_POS_MODE | mavlink.EKF_UNINITIALIZED | mavlink.EKF_GPS_GLITCHING


def ekf_flags_healthy(flags: int) -> bool:
    """ArduPilot's test for position control: attitude, horizontal velocity and a horizontal
    position (absolute or relative), not in constant-position mode, not glitching."""
    return flags & EKF_NEEDED == EKF_NEEDED and bool(flags & EKF_POSITION) and not flags & EKF_BAD


def result_name(result: int) -> str:
    e = mavlink.enums["MAV_RESULT"].get(result)
    return e.name if e is not None else f"MAV_RESULT({result})"


def _finite(*xs: float) -> bool:
    return all(isinstance(x, int | float) and not isinstance(x, bool) and math.isfinite(x) for x in xs)


# ------------------------------------------------------------------ the service


class VehicleService:
    """The MAVLink side of one ground station.

    Args:
        gs: the ground station (bus, alarms, links, supervisor, config).
        settings: the `[mavlink]` table.
    """

    def __init__(self, gs: Station, settings: MavlinkSettings) -> None:
        self.gs = gs
        self.s = settings
        self.bus = gs.bus
        # with outputs, forwarding runs in the forwarder process (or inline, on this loop)
        self.use_forwarder = bool(gs.config.mavlink_out) and settings.forwarder == "process"
        inline = bool(gs.config.mavlink_out) and not self.use_forwarder
        self.forwarder: ForwarderProcess | None = None
        self.forwarder_starts = 0
        self._forwarder_addresses: list[tuple[str, int] | None] = []
        self.link = MavlinkLink(gs.config.mavlink, on_message=self._on_message,
                                on_bytes=self._forward_from_vehicle if inline else None,
                                source_system=settings.sysid,
                                source_component=settings.compid, reply=settings.reply,
                                pin="vehicle", pin_silence_s=settings.link_timeout_s)
        self.signing_key: bytes | None = None
        if settings.signing_key_file:
            try:
                self.signing_key = load_signing_key(settings.signing_key_file)
            except ValueError as exc:
                raise ConfigError(f"[mavlink].signing_key_file: {exc}") from None
            self.link.setup_signing(self.signing_key, link_id=settings.signing_link_id)
        elif settings.require_signing:
            raise ConfigError("[mavlink].require_signing needs [mavlink].signing_key_file "
                              "(or --mavlink-signing-key): the key the aircraft and the outputs sign with")
        # further links to the same autopilot (a repeated --mavlink): de-duplicated, the
        # commands on the best live one (vehicle/redundant.py)
        self.extra_links: list[MavlinkLink] = []
        for i, url in enumerate(gs.config.mavlink_extra):
            extra = MavlinkLink(url, source_system=settings.sysid, source_component=settings.compid,
                                reply=settings.reply, pin="vehicle", pin_silence_s=settings.link_timeout_s)
            if self.signing_key is not None:
                extra.setup_signing(self.signing_key, link_id=(settings.signing_link_id + i + 1) % 256)
            self.extra_links.append(extra)
        self.redundant: RedundantLinks | None = None
        if self.extra_links:
            self.redundant = RedundantLinks([self.link, *self.extra_links], self._on_message,
                                            link_timeout_s=settings.link_timeout_s)
            if inline:  # the outputs follow the aircraft over another link while the first is silent
                self.redundant.on_failover_bytes = self._forward_from_vehicle
        self.outputs: list[MavlinkLink] = []
        for url in gs.config.mavlink_out:
            # an output's `udp:` sends, like MAVProxy's --out udp:
            out = MavlinkLink(url, source_system=settings.sysid, source_component=settings.compid, output=True,
                              pin="gcs", pin_silence_s=settings.link_timeout_s)
            out.on_bytes = None if self.use_forwarder else self._forward_to_vehicle
            out.on_message = self._make_output_handler(out)
            if settings.require_signing and self.signing_key is not None:
                out.setup_signing(self.signing_key, sign_outgoing=False)  # unsigned: never forwarded
            self.outputs.append(out)
        self.monitor = LinkMonitor("mavlink", timeout_s=settings.link_timeout_s,
                                   severity="critical", expected=True)
        self.target: tuple[int, int] | None = None
        self.last_heartbeat: Heartbeat | None = None
        self.last_hb_mono: float | None = None
        self.connected = False
        self.connections = 0
        self.overridden: set[str] = set()  # messages whose rate an output asked for
        self.stream_results: dict[str, str] = {}
        self._pending: dict[int, asyncio.Future[Any]] = {}
        self._cmd_locks: dict[int, asyncio.Lock] = {}
        self._connect_event = asyncio.Event()
        self._hb_event = asyncio.Event()
        self.handler_errors = 0
        # pinned peers: {url: (peer changes, refused datagrams, monotonic time of the last refusal)}
        self._pin_seen: dict[str, tuple[int, int, float]] = {}
        # Another GCS using our system id: {(where, compid): last seen, monotonic}
        self.sysid_conflicts: dict[tuple[str, int], float] = {}
        self._sent_heartbeats: deque[bytes] = deque(maxlen=4)  # to tell our own echo from a twin
        self._last_sensors: tuple[int, int, int] | None = None
        self.statustexts = StatusTextAssembler()
        self.ids = {cls.msgname: mid for mid, cls in mavlink.mavlink_map.items()}
        self.ready = asyncio.Event()  # set once the sockets are open
        # the autopilot's parameters, fed by PARAM_VALUE below, sent through `send` (params.py)
        self.params = ParamCache(self.send, self.link.mav, self._param_target, attempts=settings.retries)
        self._handlers: dict[str, Callable[[Any, float], None]] = {
            "ATTITUDE": self._on_attitude,
            "LOCAL_POSITION_NED": self._on_local_position,
            "GLOBAL_POSITION_INT": self._on_global_position,
            "VFR_HUD": self._on_vfr_hud,
            "SYS_STATUS": self._on_sys_status,
            "BATTERY_STATUS": self._on_battery_status,
            "STATUSTEXT": self._on_statustext,
            "EKF_STATUS_REPORT": self._on_ekf_status,
            "GPS_RAW_INT": self._on_gps_raw,
            "COMMAND_ACK": self._on_command_ack,
            "PARAM_VALUE": self._on_param_value,
            "TIMESYNC": self._on_timesync,
            "SYSTEM_TIME": self._on_system_time,
        }
        self.clock = BootClock()  # the autopilot's boot clock on ours (vehicle/timesync.py)
        self._next_clock_probe = 0.0

    # ------------------------------------------------------------ lifecycle

    async def start(self) -> None:
        if self.use_forwarder:
            await self._start_forwarder()
        else:
            await self.link.start()
            for out in self.outputs:
                await out.start()
        for extra in self.extra_links:
            await extra.start()
        self.ready.set()

    async def _start_forwarder(self) -> None:
        # a restart binds the ports the last forwarder had, also where the URL asked for any
        # free one (":0"), so the aircraft and the other GCS find it where they left it
        prev = self._forwarder_addresses
        urls = [self.gs.config.mavlink, *self.gs.config.mavlink_out]
        urls = [_same_port(u, prev[i] if i < len(prev) else None) for i, u in enumerate(urls)]
        fwd = ForwarderProcess(urls[0], urls[1:], self.s.reply, self.signing_key, self._on_output_bytes,
                               pin_silence_s=self.s.link_timeout_s, require_signing=self.s.require_signing,
                               nice=self.s.forwarder_nice)
        await fwd.start()  # a busy port: OSError, a failure of the task (retried), as in-process
        self.forwarder = fwd
        self.forwarder_starts += 1
        self._forwarder_addresses = [fwd.vehicle.local_address] + [o.local_address for o in fwd.outputs]
        self.link.transport = fwd.vehicle
        fwd.vehicle.on_data = self.link.data_callback
        for out, tr in zip(self.outputs, fwd.outputs, strict=True):
            out.transport = tr
        self.gs.alarms.clear("mavlink.forwarder_down")

    def _on_output_bytes(self, index: int, data: bytes) -> None:
        if 0 <= index < len(self.outputs):
            self.outputs[index].feed(data)

    async def run_forwarder(self) -> None:
        """Wait while the forwarder process lives; when it dies, raise an alarm and fail the task
        (the supervisor then starts the link, and a new forwarder, again)."""
        fwd = self.forwarder
        if fwd is None:
            await asyncio.Event().wait()  # no forwarder process: nothing to watch
            return
        try:
            await fwd.wait_dead()
        except Exception as exc:
            if not fwd.closing:
                self.gs.alarms.raise_("mavlink.forwarder_down", "critical", "mavlink",
                                      f"{exc}: forwarding to the other GCS stopped; restarting it")
            raise

    async def stop(self) -> None:
        self.ready.clear()
        await self.link.stop()
        for extra in self.extra_links:
            await extra.stop()
        for out in self.outputs:
            await out.stop()
        fwd, self.forwarder = self.forwarder, None
        if fwd is not None:
            await fwd.close()

    # ------------------------------------------------------------ forwarding (hot path)

    def _forward_from_vehicle(self, data: bytes) -> None:
        for out in self.outputs:
            out.send_bytes(data)

    def _forward_to_vehicle(self, data: bytes) -> None:
        red = self.redundant
        if red is not None:  # what a GCS beside us sends goes out on the active link
            red.links[red.choose()].send_bytes(data)
            return
        self.link.send_bytes(data)

    def _make_output_handler(self, out: MavlinkLink) -> Any:
        def on_output_message(m: Any) -> None:
            # An output (QGroundControl, MAVProxy) asked for a rate: remember it, never override.
            t = m._type
            if t == "HEARTBEAT":
                self._check_gcs_heartbeat(m, out.url)
            elif t in ("COMMAND_LONG", "COMMAND_INT") and m.command == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL:
                cls = mavlink.mavlink_map.get(int(m.param1))
                if cls is not None:
                    self.overridden.add(cls.msgname)
            elif t == "REQUEST_DATA_STREAM":
                self.overridden.update(DATA_STREAM_MESSAGES.get(int(m.req_stream_id), ()))
        return on_output_message

    # ------------------------------------------------------------ receive

    def _on_message(self, m: Any) -> None:
        try:
            self._dispatch(m)
        except Exception:  # a malformed field must never take the link down
            self.handler_errors += 1
            log.debug("mavlink handler failed on %s", m._type, exc_info=True)

    def _dispatch(self, m: Any) -> None:
        now = time.time()
        t = m._type
        self.bus.publish("mavlink/raw", MavlinkRaw(now, t, bytes(m._msgbuf)))
        h = m._header
        src = (h.srcSystem, h.srcComponent)
        if t == "HEARTBEAT":
            if not self._is_autopilot(m):
                self._check_gcs_heartbeat(m, self.link.url)
                return
            if self.target is None or (src != self.target and not self._heartbeat_fresh()):
                if self.target != src:
                    log.info("vehicle found: sysid %d compid %d", *src)
                    if self.target is not None:
                        self.params.reset()  # another vehicle: its own parameters
                self.target = src
            if src != self.target:
                return
            self.monitor.rx()
            self._on_heartbeat(m, now)
            return
        if t == "RADIO_STATUS":
            # from the telemetry radio itself (a SiK radio has its own sysid, 51 '3'), or the
            # autopilot: either way it describes our link to the aircraft
            self._on_radio_status(m, now)
            return
        if src != self.target:
            return  # a companion's, a gimbal's, another GCS's: forwarded and recorded, not ours
        self.monitor.rx()
        handler = self._handlers.get(t)
        if handler is not None:
            handler(m, now)

    def _on_attitude(self, m: Any, now: float) -> None:
        # FRD/NED -> FLU/ENU (docs/frames.md): the 50 Hz hot path, through the tested functions
        # (unpacked, not starred into the constructor: a plain positional call is cheaper)
        roll, pitch, yaw = attitude_frd_to_flu(m.roll, m.pitch, m.yaw)
        p, q, r = rates_frd_to_flu(m.rollspeed, m.pitchspeed, m.yawspeed)
        self.bus.publish("vehicle/attitude", Attitude(now, roll, pitch, yaw, p, q, r))

    def _on_local_position(self, m: Any, now: float) -> None:
        x, y, z = ned_to_enu(m.x, m.y, m.z)
        vx, vy, vz = ned_to_enu(m.vx, m.vy, m.vz)
        self.bus.publish("vehicle/local_position", LocalPosition(now, x, y, z, vx, vy, vz))

    def _on_global_position(self, m: Any, now: float) -> None:
        self.bus.publish("vehicle/global_position", GlobalPosition(
            now, m.lat / 1e7, m.lon / 1e7, m.alt / 1000.0, m.relative_alt / 1000.0))

    def _on_vfr_hud(self, m: Any, now: float) -> None:
        self.bus.publish("vehicle/hud", VfrHud(
            now, float(m.airspeed), float(m.groundspeed), float(m.heading), float(m.throttle),
            float(m.alt), float(m.climb)))

    def _on_sys_status(self, m: Any, now: float) -> None:
        self._on_sensor_health(m, now)
        self.bus.publish("vehicle/battery", Battery(
            now, m.voltage_battery / 1000.0,
            m.current_battery / 100.0 if m.current_battery >= 0 else math.nan,
            float(m.battery_remaining) if m.battery_remaining >= 0 else math.nan))

    def _on_sensor_health(self, m: Any, now: float) -> None:
        present, enabled, health = (int(m.onboard_control_sensors_present),
                                    int(m.onboard_control_sensors_enabled),
                                    int(m.onboard_control_sensors_health))
        if (present, enabled, health) == self._last_sensors:
            return  # SYS_STATUS comes at 2 Hz; its sensor bits rarely change
        self._last_sensors = (present, enabled, health)
        bad = tuple(sensor_name(bit) for bit in SENSOR_BITS if enabled & bit and present & bit and not health & bit)
        self.bus.publish("vehicle/sensors", SensorHealth(now, present, enabled, health, bad))

    def _on_ekf_status(self, m: Any, now: float) -> None:
        flags = int(m.flags)
        self.bus.publish("vehicle/ekf", EkfStatus(
            now, flags, float(m.velocity_variance), float(m.pos_horiz_variance),
            float(m.pos_vert_variance), float(m.compass_variance), ekf_flags_healthy(flags)))

    def _on_gps_raw(self, m: Any, now: float) -> None:
        hdop = m.eph / 100.0 if m.eph != 65535 else math.nan
        self.bus.publish("vehicle/gps", GpsRaw(now, int(m.fix_type), int(m.satellites_visible), hdop,
                                               m.lat / 1e7, m.lon / 1e7))

    def _on_radio_status(self, m: Any, now: float) -> None:
        self.bus.publish("vehicle/radio", RadioStatus(
            now, int(m.rssi), int(m.remrssi), int(m.noise), int(m.remnoise), int(m.rxerrors),
            int(m.fixed), int(m.txbuf)))

    def _on_battery_status(self, m: Any, now: float) -> None:
        if m.id != 0:
            return
        cells = [v for v in m.voltages if v != 65535]
        # ArduPilot sends cell voltages where its monitor has them, else the pack's voltage in
        # the first entry (split over more entries above 65.534 V): cells only if all look like one
        per_cell = tuple(v / 1000.0 for v in cells) if cells and all(500 <= v <= 5000 for v in cells) else ()
        state = int(getattr(m, "charge_state", 0) or 0)
        self.bus.publish("vehicle/battery", Battery(
            now, sum(cells) / 1000.0,
            m.current_battery / 100.0 if m.current_battery >= 0 else math.nan,
            float(m.battery_remaining) if m.battery_remaining >= 0 else math.nan,
            state if 0 <= state <= 7 else 0, per_cell))

    def _on_statustext(self, m: Any, now: float) -> None:
        # chunks (MAVLink 2 `id`/`chunk_seq`) reassembled; the alarms, the log panel and the
        # recording take whole texts from `vehicle/statustext` (vehicle/statuslog.py)
        for whole in self.statustexts.feed(m.severity, m.text, getattr(m, "id", 0),
                                           getattr(m, "chunk_seq", 0), time.monotonic()):
            self.bus.publish("vehicle/statustext", StatusText(now, whole.severity, whole.text))

    def _on_param_value(self, m: Any, now: float) -> None:
        self.params.on_param_value(m)

    def _on_timesync(self, m: Any, now: float) -> None:
        est = self.clock.on_timesync(m)
        if est is not None:
            self.bus.publish("vehicle/clock", est)

    def _on_system_time(self, m: Any, now: float) -> None:
        self.clock.on_system_time(m)

    def _param_target(self) -> tuple[int, int] | None:
        return self.target if self._unavailable() is None else None

    def _on_command_ack(self, m: Any, now: float) -> None:
        # Ours only if addressed to our system AND component (0, 0: a MAVLink 1 ack without the
        # target fields). Anything else answers another GCS's command, e.g. forwarded from an output.
        ts, tc = m.target_system, m.target_component
        if (ts, tc) != (self.s.sysid, self.s.compid) and (ts, tc) != (0, 0):
            return
        fut = self._pending.get(int(m.command))
        if fut is not None and not fut.done() and m.result != mavlink.MAV_RESULT_IN_PROGRESS:
            fut.set_result(m)

    def _check_gcs_heartbeat(self, m: Any, where: str) -> None:
        """A GCS heartbeat with our system id that is not our own: raise the conflict alarm."""
        if m.type != mavlink.MAV_TYPE_GCS or m.get_srcSystem() != self.s.sysid:
            return
        if bytes(m.get_msgbuf()) in self._sent_heartbeats:
            return  # our own heartbeat echoed back (a loopback, a broadcast)
        key = (where, m.get_srcComponent())
        if key not in self.sysid_conflicts:
            log.warning("mavlink: another GCS with our system id %d (compid %d) on %s",
                        self.s.sysid, key[1], where)
        self.sysid_conflicts[key] = time.monotonic()
        self.gs.alarms.raise_(
            "mavlink.sysid_conflict", "warning", "mavlink",
            f"another GCS uses our system id {self.s.sysid} (compid {key[1]}) on {where}: "
            "set [mavlink].sysid or the other GCS's id to a free one")

    @staticmethod
    def _is_autopilot(m: Any) -> bool:
        return m.autopilot != mavlink.MAV_AUTOPILOT_INVALID and m.type not in NOT_A_VEHICLE

    def _heartbeat_fresh(self) -> bool:
        return self.last_hb_mono is not None and time.monotonic() - self.last_hb_mono <= self.s.link_timeout_s

    def _on_heartbeat(self, m: Any, now: float) -> None:
        armed = bool(m.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
        hb = Heartbeat(now, mode_name(m.custom_mode, int(m.type)), int(m.custom_mode), armed,
                       int(m.system_status), int(m.type), int(m.autopilot),
                       m.get_srcSystem(), m.get_srcComponent())
        was = self.connected
        self.last_heartbeat = hb
        self.last_hb_mono = time.monotonic()
        self.connected = True
        self.monitor.set_down(None)
        self.bus.publish("vehicle/heartbeat", hb)
        self._hb_event.set()
        self._hb_event = asyncio.Event()
        if not was:
            self.connections += 1
            self._connect_event.set()

    # ------------------------------------------------------------ tasks

    async def run_heartbeat(self) -> None:
        """Our GCS heartbeat to the vehicle, at `heartbeat_hz`."""
        period = 1.0 / max(self.s.heartbeat_hz, 0.01)
        while True:
            self.send_heartbeat()
            mono = time.monotonic()
            if self.target is not None and mono >= self._next_clock_probe:
                self._next_clock_probe = mono + 1.0  # TIMESYNC at 1 Hz: the boot clock's offset
                self.send(self.clock.probe(self.link.mav))
            await asyncio.sleep(period)

    def send_heartbeat(self) -> None:
        hb = self.link.mav.heartbeat_encode(
            mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, mavlink.MAV_STATE_ACTIVE)
        if self.redundant is not None:  # on every link, so each channel knows its GCS
            self._sent_heartbeats.extend(self.redundant.send_all(hb))
            return
        self._sent_heartbeats.append(self.link.send(hb))

    def send(self, msg: Any) -> None:
        """Send a command-type message to the vehicle and record it on `mavlink/raw` ("out")."""
        if self.redundant is not None:  # the best live link; kill, land, stream requests on all
            data = self.redundant.send(msg, everywhere_class(msg, FORCE_MAGIC))
        else:
            data = self.link.send(msg)
        self.bus.publish("mavlink/raw", MavlinkRaw(time.time(), msg.get_type(), data, "out"))

    async def run_watch(self) -> None:
        """Turns a silent autopilot into a lost link (and a reconnection later into stream requests)."""
        while True:
            # garbage, bad CRCs, malformed fields and (signing) unsigned or badly signed
            # messages count as the link's rejected messages
            st = self.link.stats
            self.monitor.rejected = st.bad_data + self.handler_errors + st.unsigned_dropped + st.bad_signature \
                + sum((pin_state(self.link.transport) or {}).get("refused", {}).values())
            self._watch_transport()
            self._watch_conflicts()
            self._watch_links()
            self._watch_pins()
            for part in self.statustexts.expire(time.monotonic()):  # a chunk lost on the way
                self.bus.publish("vehicle/statustext", StatusText(time.time(), part.severity, part.text))
            if self.connected and not self._heartbeat_fresh():
                self.connected = False
                age = time.monotonic() - (self.last_hb_mono or 0.0)
                self.monitor.set_down(f"no autopilot heartbeat for {age:.1f} s")
                log.warning("mavlink: vehicle lost (no heartbeat for %.1f s)", age)
            await asyncio.sleep(0.1)

    def _watch_transport(self) -> None:
        """A serial device that went away: an alarm for as long as it is gone (it is reopened)."""
        tr = self.link.transport
        if tr is None or not hasattr(tr, "last_error"):
            return
        # gone = an error to show: the forwarder process's link (a UDP one too) has no report
        # yet while it starts, which is not a serial device that went away
        if not tr.connected and tr.last_error is not None:
            why = f"serial link {self.link.url} gone ({tr.last_error}); reopening"
            self.gs.alarms.raise_("mavlink.serial", "critical", "mavlink", why)
            self.monitor.set_down(why)  # the link shows lost, with why (a heartbeat releases it)
        elif self.gs.alarms.is_active("mavlink.serial"):
            self.gs.alarms.clear("mavlink.serial")
            if (self.monitor.forced_down or "").startswith("serial link"):
                self.monitor.set_down(None)  # the device is back: up on its first heartbeat
            log.info("mavlink: serial link %s back", self.link.url)

    def _watch_pins(self) -> None:
        """The pinned peers (devices/mavlink/transport.py): an alarm naming both addresses when
        one is replaced, and one while datagrams from others are being refused."""
        now = time.monotonic()
        links = [(ln.url, ln.transport) for ln in (self.link, *self.extra_links, *self.outputs)]
        for url, tr in links:
            ps = pin_state(tr)
            if ps is None:
                continue
            # only valid MAVLink from an address not the peer's alarms (the transport judges:
            # garbage, and the peer's own link before it proved itself, are counted, not alarmed)
            changes = int(ps.get("peer_changes", 0))
            refused = int(ps.get("alarming", 0))
            seen_changes, seen_refused, _ = self._pin_seen.get(url, (0, 0, 0.0))
            last_refused_mono = self._pin_seen.get(url, (0, 0, 0.0))[2]
            if changes > seen_changes and (ch := ps.get("last_peer_change")):
                self.gs.alarms.event(
                    "mavlink.peer_changed", "warning", "mavlink",
                    f"{url}: the peer moved from {_addr(ch.get('from'))} to {_addr(ch.get('to'))} "
                    f"after {float(ch.get('silent_s') or 0):.1f} s of silence")
            if refused > seen_refused:
                last_refused_mono = now
                lr = ps.get("last_alarming") or {}
                self.gs.alarms.raise_(
                    "mavlink.foreign_source", "warning", "mavlink",
                    f"{url}: datagrams refused from {_addr(lr.get('from'))} ({lr.get('reason')}); "
                    f"the peer is {_addr(ps.get('peer'))}")
            self._pin_seen[url] = (changes, refused, last_refused_mono)
        if self.gs.alarms.is_active("mavlink.foreign_source") and all(
                now - t > FOREIGN_QUIET_S for (_, _, t) in self._pin_seen.values()):
            self.gs.alarms.clear("mavlink.foreign_source")

    def _watch_links(self) -> None:
        """Several links: TIMESYNC probes, the active link, and `mavlink.link_lost` for each
        link gone silent while the vehicle is still heard (its loss is `mavlink.lost`)."""
        red = self.redundant
        if red is None:
            return
        red.tick()
        if red.newly_live() and self.connected:
            self._connect_event.set()  # a link (back) up: the stream requests again, on every link
        lost = red.lost_links() if self.connected else []
        if lost:
            names = ", ".join(f"{h.url} (silent {time.monotonic() - (h.last_rx or 0.0):.1f} s)" for h in lost)
            active = red.health[red.active].url
            self.gs.alarms.raise_("mavlink.link_lost", "warning", "mavlink",
                                  f"MAVLink link lost: {names}; flying on {active}")
        elif self.gs.alarms.is_active("mavlink.link_lost"):
            self.gs.alarms.clear("mavlink.link_lost")

    def _watch_conflicts(self) -> None:
        if not self.sysid_conflicts:
            return
        now = time.monotonic()
        for key, seen in list(self.sysid_conflicts.items()):
            if now - seen > max(5.0, 3 * self.s.link_timeout_s):
                del self.sysid_conflicts[key]
        if not self.sysid_conflicts:
            self.gs.alarms.clear("mavlink.sysid_conflict")

    async def run_streams(self) -> None:
        """On each (re)connection, ask for our stream rates, except those an output set."""
        while True:
            await self._connect_event.wait()
            self._connect_event.clear()
            # a udpin link could not send before it heard the vehicle: introduce ourselves now
            self.send_heartbeat()
            await self.request_streams()

    async def request_streams(self) -> dict[str, str]:
        for name, rate_hz in self.s.stream_rates.items():
            if name in self.overridden:
                self.stream_results[name] = "left to an output"
                continue
            msg_id = self.ids.get(name)
            if msg_id is None:
                self.stream_results[name] = "unknown message"
                continue
            interval_us = -1.0 if rate_hz < 0 else (0.0 if rate_hz == 0 else 1e6 / rate_hz)
            res = await self.command_long(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, float(msg_id), interval_us)
            self.stream_results[name] = res.detail if not res.ok else f"{rate_hz:g} Hz"
        return dict(self.stream_results)

    # ------------------------------------------------------------ commands

    def _unavailable(self) -> CommandResult | None:
        if self.target is None:
            return CommandResult(False, "unavailable", "no vehicle: no autopilot heartbeat heard yet")
        if not self._heartbeat_fresh():
            return CommandResult(False, "unavailable", "vehicle link lost: no autopilot heartbeat")
        return None

    async def command_long(self, command: int, *params: float) -> CommandResult:
        """COMMAND_LONG to the vehicle, awaiting COMMAND_ACK with timeout and retries.

        Args:
            command: MAV_CMD number.
            params: up to 7 parameters (the rest are 0).
        """
        bad = self._unavailable()
        if bad is not None:
            return bad
        assert self.target is not None
        p = [float(x) for x in params] + [0.0] * (7 - len(params))
        name = mavlink.enums["MAV_CMD"][command].name if command in mavlink.enums["MAV_CMD"] else str(command)
        lock = self._cmd_locks.setdefault(command, asyncio.Lock())
        async with lock:  # one in flight per command id: acks carry only the command id
            loop = asyncio.get_running_loop()
            for confirmation in range(max(1, self.s.retries)):
                fut: asyncio.Future[Any] = loop.create_future()
                self._pending[command] = fut
                self.send(self.link.mav.command_long_encode(
                    self.target[0], self.target[1], command, confirmation, *p))
                try:
                    ack = await asyncio.wait_for(fut, self.s.ack_timeout_s)
                except TimeoutError:
                    lost = self._unavailable()
                    if lost is not None:  # the link dropped while the command was pending
                        return CommandResult(False, "unavailable", f"{name}: {lost.detail}")
                    continue
                finally:
                    self._pending.pop(command, None)
                rname = result_name(int(ack.result))
                if ack.result == mavlink.MAV_RESULT_ACCEPTED:
                    return CommandResult(True, "accepted", f"{name}: {rname}",
                                         data={"result": rname, "attempts": confirmation + 1})
                return CommandResult(False, "refused", f"{name}: {rname}",
                                     data={"result": rname, "attempts": confirmation + 1})
        return CommandResult(False, "timeout",
                             f"{name}: no COMMAND_ACK after {self.s.retries} tries of {self.s.ack_timeout_s:g} s")

    async def wait_heartbeat(self, pred: Any, timeout_s: float) -> bool:
        """Wait until a heartbeat satisfies `pred` (or the current one does)."""
        deadline = time.monotonic() + timeout_s
        while True:
            hb = self.last_heartbeat
            if hb is not None and pred(hb):
                return True
            left = deadline - time.monotonic()
            if left <= 0:
                return False
            try:
                await asyncio.wait_for(self._hb_event.wait(), left)
            except TimeoutError:
                return False

    async def set_mode(self, cmd: SetModeCommand) -> CommandResult:
        name = str(getattr(cmd, "mode", "")).strip().upper()
        # pymavlink's mode table for the vehicle's type (its heartbeat; Copter's before one)
        mav_type = self.last_heartbeat.mav_type if self.last_heartbeat else mavlink.MAV_TYPE_QUADROTOR
        number = mode_number(name, mav_type)
        if number is None:
            return CommandResult(False, "invalid", f"unknown mode {cmd.mode!r}; this vehicle's modes: "
                                 + ", ".join(mode_table(mav_type).values()))
        res = await self.command_long(mavlink.MAV_CMD_DO_SET_MODE,
                                      mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, number)
        unsupported = res.status == "refused" and res.data.get("result") == "MAV_RESULT_UNSUPPORTED"
        if (unsupported or res.status == "timeout") and self.target is not None:
            # An autopilot without DO_SET_MODE (refuses or ignores it): the legacy SET_MODE
            # message, which has no ack; the heartbeat is the confirmation.
            self.send(self.link.mav.set_mode_encode(
                self.target[0], mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, number))
            res = CommandResult(True, "accepted", "SET_MODE sent (DO_SET_MODE not answered)")
        if not res.ok:
            return res
        if await self.wait_heartbeat(lambda hb: hb.custom_mode == number, self.s.mode_confirm_s):
            return CommandResult(True, "accepted", f"mode {name}", data={**res.data, "mode": name})
        lost = self._unavailable()
        if lost is not None:
            return CommandResult(False, "unavailable", f"mode {name}: {lost.detail}")
        shown = self.last_heartbeat.mode if self.last_heartbeat else "?"
        return CommandResult(False, "timeout",
                             f"mode {name} acknowledged but the heartbeat still shows {shown}")

    async def arm(self, cmd: ArmCommand) -> CommandResult:
        arm = bool(cmd.arm)
        res = await self.command_long(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1.0 if arm else 0.0,
                                      FORCE_MAGIC if cmd.force else 0.0)
        if not res.ok:
            return res
        confirmed = await self.wait_heartbeat(lambda hb: hb.armed == arm, self.s.mode_confirm_s)
        return CommandResult(True, "accepted", "armed" if arm else "disarmed",
                             data={**res.data, "armed": arm, "confirmed": confirmed})

    async def goto(self, cmd: GotoCommand) -> CommandResult:
        if not _finite(cmd.x, cmd.y, cmd.z) or (cmd.yaw is not None and not _finite(cmd.yaw)):
            return CommandResult(False, "invalid", "goto: x, y, z (and yaw) must be finite numbers")
        if abs(cmd.x) > GOTO_MAX_XY_M or abs(cmd.y) > GOTO_MAX_XY_M or not GOTO_MIN_Z_M <= cmd.z <= GOTO_MAX_Z_M:
            return CommandResult(False, "invalid", f"goto: target outside |x|,|y| <= {GOTO_MAX_XY_M:g} m, "
                                 f"{GOTO_MIN_Z_M:g} <= z <= {GOTO_MAX_Z_M:g} m")
        bad = self._unavailable()
        if bad is not None:
            return bad
        hb = self.last_heartbeat
        assert hb is not None and self.target is not None
        if hb.mode != "GUIDED":
            return CommandResult(False, "refused", f"goto needs GUIDED mode; the vehicle is in {hb.mode}")
        if not hb.armed:
            return CommandResult(False, "refused", "goto: the vehicle is not armed")
        xn, yn, zn = enu_to_ned(cmd.x, cmd.y, cmd.z)
        mask = 0b0000_1101_1111_1000  # use position only: ignore velocity, acceleration, yaw rate, yaw
        yaw_ned = 0.0
        if cmd.yaw is not None:
            mask &= ~1024
            yaw_ned = attitude_flu_to_frd(0.0, 0.0, cmd.yaw)[2]
        self.send(self.link.mav.set_position_target_local_ned_encode(
            0, self.target[0], self.target[1], mavlink.MAV_FRAME_LOCAL_NED, mask,
            xn, yn, zn, 0, 0, 0, 0, 0, 0, yaw_ned, 0))
        return CommandResult(True, "accepted", "position target sent",
                             data={"target_ned": [xn, yn, zn]})

    async def vision(self, cmd: VisionPoseCommand) -> CommandResult:
        if not _finite(*cmd.p, *cmd.q):
            return CommandResult(False, "invalid", "vision: non-finite pose")
        bad = self._unavailable()
        if bad is not None:
            return bad
        try:
            q = quat_normalize(cmd.q)
        except ValueError:
            return CommandResult(False, "invalid", "vision: q is not a rotation quaternion")
        xn, yn, zn = enu_to_ned(*cmd.p)
        roll, pitch, yaw = attitude_flu_to_frd(*quat_to_euler(q))
        self.send(self.link.mav.vision_position_estimate_encode(
            int(cmd.usec), xn, yn, zn, roll, pitch, yaw))
        return CommandResult(True, "accepted", "sent")

    # ------------------------------------------------------------ state

    def state(self) -> dict[str, Any]:
        return {
            "url": self.link.url,
            "target": list(self.target) if self.target else None,
            "connected": self.connected,
            "connections": self.connections,
            "sysid": self.s.sysid,
            "compid": self.s.compid,
            # the modes `POST /api/vehicle/mode` takes: pymavlink's table for the vehicle's type
            "modes": list(mode_table(self.last_heartbeat.mav_type if self.last_heartbeat
                                     else mavlink.MAV_TYPE_QUADROTOR).values()),
            "stats": self.link.stats.as_dict(),
            "signing": {"enabled": self.link.signing,
                        "unsigned_dropped": self.link.stats.unsigned_dropped,
                        "bad_signature": self.link.stats.bad_signature},
            "sysid_conflicts": [{"where": w, "compid": c} for (w, c) in self.sysid_conflicts],
            "transport": self._transport_state(),
            "handler_errors": self.handler_errors,
            "streams": dict(self.stream_results),
            "rates_set_by_outputs": sorted(self.overridden),
            "outputs": [{"url": o.url, "rx_bytes": o.stats.rx_bytes,
                         "tx_bytes": o.transport.tx_bytes if o.transport else 0,
                         "local": list(a) if (a := o.local_address) else None,
                         "unsigned_dropped": o.stats.unsigned_dropped, "bad_signature": o.stats.bad_signature,
                         "pin": pin_state(o.transport)} for o in self.outputs],
            "forwarder": self._forwarder_state(),
            # several links (a repeated --mavlink): each one's health, `active` the one commands use
            "links": self.redundant.state() if self.redundant is not None else None,
        }

    def _forwarder_state(self) -> dict[str, Any] | None:
        if not self.gs.config.mavlink_out:
            return None
        if not self.use_forwarder:
            return {"mode": "inline"}
        fwd = self.forwarder
        st = fwd.status if fwd is not None else {}
        return {"mode": "process", "alive": fwd is not None and not fwd.dead.is_set(),
                "pid": fwd.pid if fwd is not None else None, "starts": self.forwarder_starts,
                "to_main_dropped": st.get("to_main_dropped", 0),
                # require_signing: what the forwarder itself dropped from each output
                "outputs": [{k: o.get(k, 0) for k in ("unsigned_dropped", "bad_signature")}
                            for o in st.get("outputs") or []],
                "send_dropped": fwd.send_dropped if fwd is not None else 0}


    def _transport_state(self) -> dict[str, Any]:
        return transport_state(self.link.transport)
