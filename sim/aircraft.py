"""The simulated ArduPilot Copter's MAVLink side, over a `sim.dynamics.FullModel`.

Real MAVLink (pymavlink's encoder) on a real socket, so any standard client (pymavlink mavutil,
QGroundControl, MAVProxy, the ground station) takes it for an ArduPilot quadrotor:

- HEARTBEAT as MAV_TYPE_QUADROTOR / MAV_AUTOPILOT_ARDUPILOTMEGA, ArduPilot custom_mode numbers,
  the armed flag in base_mode; ATTITUDE (FRD/NED), LOCAL_POSITION_NED, GLOBAL_POSITION_INT (from
  a fixed home), GPS_RAW_INT, VFR_HUD, SYS_STATUS, BATTERY_STATUS (a draining 6S pack),
  STATUSTEXT on events, AUTOPILOT_VERSION and HOME_POSITION on request; a small parameter
  table (PARAM_REQUEST_LIST/READ, PARAM_SET), an empty mission, TIMESYNC answers.
- Low default stream rates (like ArduPilot's SRx defaults), changed by SET_MESSAGE_INTERVAL
  (interval -1 disables, 0 restores the default) and REQUEST_DATA_STREAM.
- COMMAND_LONG DO_SET_MODE, COMPONENT_ARM_DISARM, NAV_TAKEOFF, SET_MESSAGE_INTERVAL,
  REQUEST_MESSAGE answered with COMMAND_ACK, refusing what ArduPilot would; SET_MODE honoured;
  GUIDED flies to SET_POSITION_TARGET_LOCAL_NED targets; VISION_POSITION_ESTIMATE switches the
  reported position source to "vision".
- MAVLink 2 signing with `signing_key` (as ArduPilot with a key set up): everything it sends is
  signed, and unsigned (or wrongly signed) incoming messages are dropped and counted in
  `link.stats` (`unsigned_dropped`, `bad_signature`).

The world calls `tick(now)` after each batch of physics steps; without one (a test, a script),
the endpoint ticks itself at 100 Hz, and with `step_model=True` it also steps the model.
The model is ENU/FLU (docs/frames.md); everything on the wire is NED/FRD, converted here.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
import time
from typing import Any

import numpy as np

from groundstation.devices.frames import (
    attitude_flu_to_frd,
    attitude_frd_to_flu,
    enu_to_ned,
    ned_to_enu,
    rates_frd_to_flu,
)
from groundstation.devices.mavlink.link import COPTER_MODES, MavlinkLink, mavlink, mode_number

log = logging.getLogger(__name__)

HOME_LAT_DEG = 55.7855
HOME_LON_DEG = 12.5211
HOME_ALT_M = 10.0
EARTH_RADIUS_M = 6378137.0

CELLS = 6
CAPACITY_MAH = 5000.0

# Default rates (Hz) of the streams, low like an ArduPilot serial port's SRx defaults.
DEFAULT_RATES_HZ: dict[str, float] = {
    "HEARTBEAT": 1.0,
    "ATTITUDE": 4.0,
    "LOCAL_POSITION_NED": 2.0,
    "GLOBAL_POSITION_INT": 2.0,
    "GPS_RAW_INT": 1.0,
    "VFR_HUD": 2.0,
    "SYS_STATUS": 1.0,
    "BATTERY_STATUS": 1.0,
    "EKF_STATUS_REPORT": 1.0,
    "RADIO_STATUS": 1.0,  # in the field the SiK radio sends it itself (sysid 51, compid 68)
}

# REQUEST_DATA_STREAM groups (ArduPilot's assignment of these messages to streams).
STREAM_GROUPS: dict[int, tuple[str, ...]] = {
    mavlink.MAV_DATA_STREAM_EXTENDED_STATUS: ("SYS_STATUS", "GPS_RAW_INT"),
    mavlink.MAV_DATA_STREAM_POSITION: ("GLOBAL_POSITION_INT", "LOCAL_POSITION_NED"),
    mavlink.MAV_DATA_STREAM_EXTRA1: ("ATTITUDE",),
    mavlink.MAV_DATA_STREAM_EXTRA2: ("VFR_HUD",),
    mavlink.MAV_DATA_STREAM_EXTRA3: ("BATTERY_STATUS", "EKF_STATUS_REPORT"),
}

SIM_MODES = ("STABILIZE", "ALT_HOLD", "LOITER", "POSHOLD", "GUIDED", "LAND", "RTL", "BRAKE")
ARMABLE_MODES = ("STABILIZE", "ALT_HOLD", "LOITER", "POSHOLD", "GUIDED")
HOLD_MODES = ("LOITER", "POSHOLD", "BRAKE", "GUIDED")
FORCE_MAGIC = 21196

SENSORS = (mavlink.MAV_SYS_STATUS_SENSOR_3D_GYRO | mavlink.MAV_SYS_STATUS_SENSOR_3D_ACCEL
           | mavlink.MAV_SYS_STATUS_SENSOR_3D_MAG | mavlink.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
           | mavlink.MAV_SYS_STATUS_SENSOR_GPS | mavlink.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
           | mavlink.MAV_SYS_STATUS_SENSOR_BATTERY)

VISION_TIMEOUT_S = 0.5

# EKF_STATUS_REPORT flags of a healthy, GPS-aided EKF3 (attitude, velocities, positions, predictions)
EKF_HEALTHY_FLAGS = (mavlink.EKF_ATTITUDE | mavlink.EKF_VELOCITY_HORIZ | mavlink.EKF_VELOCITY_VERT
                     | mavlink.EKF_POS_HORIZ_REL | mavlink.EKF_POS_HORIZ_ABS | mavlink.EKF_POS_VERT_ABS
                     | mavlink.EKF_PRED_POS_HORIZ_REL | mavlink.EKF_PRED_POS_HORIZ_ABS)
RADIO_SYSID, RADIO_COMPID = 51, 68  # a SiK radio's own ids: '3', 'D'

# A few of ArduCopter's parameters, so GCSs that download the table (QGroundControl, MAVProxy)
# finish; PARAM_SET changes them. WPNAV_ACCEL and WPNAV_SPEED act on the model's GUIDED target
# shaping (where the model has it); the others are only stored.
DEFAULT_PARAMS: dict[str, float] = {
    "SYSID_THISMAV": 1.0,
    "FRAME_CLASS": 1.0,  # quad
    "FRAME_TYPE": 1.0,  # X
    "BATT_CAPACITY": CAPACITY_MAH,
    "BATT_MONITOR": 4.0,
    "WPNAV_SPEED": 500.0,
    "WPNAV_ACCEL": 250.0,  # cm/s/s: GUIDED's horizontal acceleration limit
    "BATT_LOW_VOLT": 21.0,
    "BATT_CRT_VOLT": 19.8,
    "BATT_LOW_MAH": 0.3 * CAPACITY_MAH,  # 30 % left: the low failsafe (ArduPilot's default is 0: off)
    "BATT_CRT_MAH": 0.15 * CAPACITY_MAH,  # 15 % left: critical
    "BATT_LOW_TIMER": 10.0,  # s below a voltage threshold before it counts
    "BATT_FS_LOW_ACT": 2.0,  # RTL
    "BATT_FS_CRT_ACT": 1.0,  # land
    "PILOT_SPEED_UP": 250.0,
    "LAND_SPEED": 50.0,
    "RTL_ALT": 200.0,
    "EK3_SRC1_POSXY": 3.0,  # GPS; 6 = ExternalNav (motion capture)
    "VISO_TYPE": 1.0,
    "SR0_EXTRA1": 4.0,
    "SR0_POSITION": 2.0,
    "SR0_EXT_STAT": 1.0,
}
# their MAV_PARAM_TYPE as ArduCopter declares them (REAL32 unless listed)
PARAM_TYPES: dict[str, int] = {
    "SYSID_THISMAV": mavlink.MAV_PARAM_TYPE_INT16, "FRAME_CLASS": mavlink.MAV_PARAM_TYPE_INT8,
    "FRAME_TYPE": mavlink.MAV_PARAM_TYPE_INT8, "BATT_CAPACITY": mavlink.MAV_PARAM_TYPE_INT32,
    "BATT_MONITOR": mavlink.MAV_PARAM_TYPE_INT8, "BATT_LOW_MAH": mavlink.MAV_PARAM_TYPE_INT32,
    "BATT_CRT_MAH": mavlink.MAV_PARAM_TYPE_INT32, "BATT_FS_LOW_ACT": mavlink.MAV_PARAM_TYPE_INT8,
    "BATT_LOW_TIMER": mavlink.MAV_PARAM_TYPE_INT8,
    "BATT_FS_CRT_ACT": mavlink.MAV_PARAM_TYPE_INT8, "PILOT_SPEED_UP": mavlink.MAV_PARAM_TYPE_INT16,
    "LAND_SPEED": mavlink.MAV_PARAM_TYPE_INT16, "RTL_ALT": mavlink.MAV_PARAM_TYPE_INT32,
    "EK3_SRC1_POSXY": mavlink.MAV_PARAM_TYPE_INT8, "VISO_TYPE": mavlink.MAV_PARAM_TYPE_INT8,
    "SR0_EXTRA1": mavlink.MAV_PARAM_TYPE_INT16, "SR0_POSITION": mavlink.MAV_PARAM_TYPE_INT16,
    "SR0_EXT_STAT": mavlink.MAV_PARAM_TYPE_INT16,
}


class AircraftEndpoint:
    """The simulated autopilot's MAVLink endpoint.

    Args:
        model: a `sim.dynamics.FullModel` (or anything with its attributes).
        url: where to talk: `udpout:HOST:PORT` (to one GCS) or `udpin:HOST:PORT` (several GCS
            may connect; each peer heard gets the streams).
        sysid, compid: our MAVLink ids (ArduPilot: 1, 1).
        step_model: when nobody calls `tick`, also step the model in the endpoint's own timer.
        home: (lat deg, lon deg, alt m AMSL) of the local frame's origin.
        signing_key: a 32-byte MAVLink 2 signing key (`devices.mavlink.link.load_signing_key`),
            or None for an unsigned link.
        battery_start: the pack's charge at start, 0..1 (a low value to try the battery alarms);
            it drains from there as the model's battery does.
    """

    def __init__(self, model: Any, url: str = "udpout:127.0.0.1:14550", sysid: int = 1,
                 compid: int = 1, step_model: bool = False,
                 home: tuple[float, float, float] = (HOME_LAT_DEG, HOME_LON_DEG, HOME_ALT_M),
                 signing_key: bytes | None = None, battery_start: float = 1.0,
                 extra_urls: list[str] | tuple[str, ...] = ()) -> None:
        self.model = model
        self.url = url
        self.sysid, self.compid = sysid, compid
        self.step_model = step_model
        self.home = home
        self.battery_start = min(1.0, max(0.0, float(battery_start)))
        self.link = MavlinkLink(url, on_message=self._on_message, source_system=sysid,
                                source_component=compid, reply="all")
        if signing_key is not None:
            self.link.setup_signing(signing_key)
        # more links to the ground station (a radio plus LTE): every frame goes out on each, the
        # same bytes (one router feeding two radios), and commands are taken from any of them
        self.extra_links = [MavlinkLink(u, on_message=self._on_message, source_system=sysid,
                                        source_component=compid, reply="all") for u in extra_urls]
        for extra in self.extra_links:
            if signing_key is not None:
                extra.setup_signing(signing_key)
        self.rx_by_link: list[dict[str, int]] = [{} for _ in range(1 + len(self.extra_links))]
        self._radio_seq = 0
        self.link.on_message = self._counted(0)
        for i, extra in enumerate(self.extra_links):
            extra.on_message = self._counted(i + 1)
        self.intervals: dict[str, float | None] = {k: 1.0 / v for k, v in DEFAULT_RATES_HZ.items()}
        self._next_due: dict[str, float] = {}
        self._t0 = time.monotonic()
        self._last_tick: float | None = None
        self._task: asyncio.Task[None] | None = None
        self.position_source = "gps"
        self._vision_last: float | None = None
        self._was_armed = bool(getattr(model, "armed", False))
        self.stats: dict[str, int] = {"sent": 0, "commands": 0, "refused": 0, "set_position_target": 0}
        self.params: dict[str, float] = dict(DEFAULT_PARAMS)
        self.params["SYSID_THISMAV"] = float(sysid)
        position = getattr(getattr(model, "params", None), "position", None)
        if position is not None and hasattr(position, "accel_xy_max"):  # what the model flies with
            self.params["WPNAV_ACCEL"] = round(float(position.accel_xy_max) * 100.0, 3)
            self.params["WPNAV_SPEED"] = round(float(position.speed_xy_max) * 100.0, 3)
        if self._was_armed and not getattr(model, "on_ground", False):
            self.mode = "POSHOLD"  # the paper's experiments: armed, hovering in POSHOLD
            self._hold_here()
        else:
            self.mode = "STABILIZE"
        self._rtl_landing = False

    # ------------------------------------------------------------ lifecycle

    async def start(self) -> None:
        """Open the socket and start the fallback timer (used when no one calls `tick`)."""
        await self.link.start()
        for extra in self.extra_links:
            await extra.start()
        self._t0 = time.monotonic()
        self._task = asyncio.get_running_loop().create_task(self._own_clock(), name="aircraft.clock")
        self.statustext(mavlink.MAV_SEVERITY_INFO, "ArduCopter V4.5.7 (simulated)")

    async def stop(self) -> None:
        if self._task is not None:
            self._task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await self._task
            self._task = None
        await self.link.stop()
        for extra in self.extra_links:
            await extra.stop()

    async def __aenter__(self) -> AircraftEndpoint:
        await self.start()
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.stop()

    @property
    def local_address(self) -> tuple[str, int] | None:
        return self.link.local_address

    async def _own_clock(self) -> None:
        dt = 0.01
        loop = asyncio.get_running_loop()
        next_t = loop.time()
        while True:
            next_t += dt
            await asyncio.sleep(max(0.0, next_t - loop.time()))
            if loop.time() - next_t > 0.2:
                next_t = loop.time()  # fell behind (busy machine): no burst to catch up
            now = time.monotonic()
            if self._last_tick is not None and now - self._last_tick < 0.05:
                continue  # the world is ticking us (and stepping the model): never step it twice
            if self.step_model:
                self.model.step(dt)
            self._tick(now)

    # ------------------------------------------------------------ streams

    def tick(self, now: float) -> None:
        """Send what is due and follow the flight mode; the world calls this after each physics batch.

        Args:
            now: monotonic time, s (a wall-clock step must not stall the streams).
        """
        self._last_tick = now
        self._tick(now)

    def _tick(self, now: float) -> None:
        try:
            self._follow_mode(now)
            for name, interval in self.intervals.items():
                if interval is None:
                    continue
                due = self._next_due.get(name)
                if due is None or now >= due:
                    # Keep the average rate at the tick's granularity, without bursts after a stall.
                    nxt = (due if due is not None else now) + interval
                    self._next_due[name] = nxt if nxt > now - interval else now + interval
                    self._send_stream(name, now)
        except Exception:  # a model hiccup must not stop the telemetry
            log.exception("aircraft tick failed")

    def _boot_ms(self, now: float) -> int:
        return int((now - self._t0) * 1000) & 0xFFFFFFFF

    def _base_mode(self) -> int:
        b = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | mavlink.MAV_MODE_FLAG_STABILIZE_ENABLED \
            | mavlink.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED
        if self.mode in ("GUIDED", "RTL", "LAND"):
            b |= mavlink.MAV_MODE_FLAG_GUIDED_ENABLED
        if self.model.armed:
            b |= mavlink.MAV_MODE_FLAG_SAFETY_ARMED
        return b

    def _send(self, msg: Any) -> None:
        data = self.link.send(msg)
        for extra in self.extra_links:
            extra.send_bytes(data)
        self.stats["sent"] += 1

    def _counted(self, index: int) -> Any:
        """The message handler of link `index`, counting what arrived on it by type."""
        counts = self.rx_by_link[index]

        def on_message(msg: Any) -> None:
            t = msg.get_type()
            counts[t] = counts.get(t, 0) + 1
            self._on_message(msg)
        return on_message

    def _send_stream(self, name: str, now: float) -> None:
        mav = self.link.mav
        m = self.model
        if name == "HEARTBEAT":
            state = mavlink.MAV_STATE_ACTIVE if m.armed else mavlink.MAV_STATE_STANDBY
            self._send(mav.heartbeat_encode(mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA,
                                            self._base_mode(), mode_number(self.mode) or 0, state))
            return
        x, y, z = (float(v) for v in m.position)
        vx, vy, vz = (float(v) for v in m.velocity)
        if name == "ATTITUDE":
            roll, pitch, yaw = (float(v) for v in m.attitude)
            p, q, r = (float(v) for v in m.rates)
            # FLU/ENU -> FRD/NED: roll same, pitch and yaw rate flip, yaw_ned = pi/2 - yaw_enu
            self._send(mav.attitude_encode(self._boot_ms(now), *attitude_flu_to_frd(roll, pitch, yaw),
                                           *rates_frd_to_flu(p, q, r)))
        elif name == "LOCAL_POSITION_NED":
            self._send(mav.local_position_ned_encode(self._boot_ms(now), *enu_to_ned(x, y, z),
                                                     *enu_to_ned(vx, vy, vz)))
        elif name in ("GLOBAL_POSITION_INT", "GPS_RAW_INT"):
            lat, lon, alt = self._global(x, y, z)
            yaw_ned = attitude_flu_to_frd(0.0, 0.0, float(m.attitude[2]))[2]
            hdg = int(round(math.degrees(yaw_ned) % 360.0 * 100)) % 36000
            if name == "GLOBAL_POSITION_INT":
                self._send(mav.global_position_int_encode(
                    self._boot_ms(now), lat, lon, alt, int(z * 1000), int(vy * 100), int(vx * 100),
                    int(-vz * 100), hdg))
            else:
                gs = math.hypot(vx, vy)
                cog = int(round(math.degrees(math.atan2(vx, vy)) % 360.0 * 100)) % 36000
                self._send(mav.gps_raw_int_encode(int((now - self._t0) * 1e6), 3, lat, lon, alt, 80, 120,
                                                  int(gs * 100), cog, 14))
        elif name == "VFR_HUD":
            yaw_ned = attitude_flu_to_frd(0.0, 0.0, float(m.attitude[2]))[2]
            self._send(mav.vfr_hud_encode(math.hypot(vx, vy), math.hypot(vx, vy),
                                          int(math.degrees(yaw_ned) % 360), 45 if m.armed else 0,
                                          self.home[2] + z, vz))
        elif name in ("SYS_STATUS", "BATTERY_STATUS"):
            frac, volts, amps = self._battery()
            if name == "SYS_STATUS":
                self._send(mav.sys_status_encode(SENSORS, SENSORS, SENSORS, 250, int(volts * 1000),
                                                 int(amps * 100), int(round(frac * 100)), 0, 0, 0, 0, 0, 0))
            else:
                cell_mv = int(volts * 1000 / CELLS)
                cells = [cell_mv] * CELLS + [65535] * (10 - CELLS)
                self._send(mav.battery_status_encode(
                    0, mavlink.MAV_BATTERY_FUNCTION_ALL, mavlink.MAV_BATTERY_TYPE_LIPO, 2500, cells,
                    int(amps * 100), int(CAPACITY_MAH * (1 - frac)), -1, int(round(frac * 100))))

        elif name == "EKF_STATUS_REPORT":
            flags = EKF_HEALTHY_FLAGS
            if self.position_source == "vision":
                flags &= ~mavlink.EKF_POS_VERT_ABS  # external nav: the height from the baro only
            self._send(mav.ekf_status_report_encode(flags, 0.03, 0.02, 0.04, 0.05, 0.0))
        elif name == "RADIO_STATUS":
            # a SiK radio's report, weaker with the distance from home
            dist = math.hypot(x, y)
            rssi = max(20, min(254, int(round(190 - 1.5 * dist))))
            # the radio is a MAVLink component of its own: its own sequence numbers too
            saved = mav.srcSystem, mav.srcComponent, mav.seq
            mav.srcSystem, mav.srcComponent, mav.seq = RADIO_SYSID, RADIO_COMPID, self._radio_seq
            try:
                self._send(mav.radio_status_encode(rssi, max(20, rssi - 6), 100, 45, 48, 0, 0))
            finally:
                self._radio_seq = mav.seq
                mav.srcSystem, mav.srcComponent, mav.seq = saved

    def _global(self, x: float, y: float, z: float) -> tuple[int, int, int]:
        lat0, lon0, alt0 = self.home
        lat = lat0 + math.degrees(y / EARTH_RADIUS_M)
        lon = lon0 + math.degrees(x / (EARTH_RADIUS_M * math.cos(math.radians(lat0))))
        return int(round(lat * 1e7)), int(round(lon * 1e7)), int(round((alt0 + z) * 1000))

    def _battery(self) -> tuple[float, float, float]:
        fn = getattr(self.model, "battery_fraction", None)
        frac = float(fn()) if callable(fn) else 1.0
        frac -= 1.0 - self.battery_start  # a pack that started low drains on from there
        frac = min(1.0, max(0.0, frac))
        amps = 22.0 if self.model.armed and not getattr(self.model, "on_ground", False) else 0.6
        volts = CELLS * (3.5 + 0.7 * frac) - 0.01 * amps  # sag under load
        return frac, volts, amps

    def statustext(self, severity: int, text: str) -> None:
        """Send a STATUSTEXT (ArduPilot's event messages)."""
        self._send(self.link.mav.statustext_encode(severity, text.encode()[:50]))

    # ------------------------------------------------------------ flight modes on the model

    def _hold_here(self) -> None:
        m = self.model
        m.position_setpoint = np.array(m.position, dtype=float)
        m.yaw_setpoint = float(m.attitude[2])
        m.control = "position"

    def _apply_mode(self, name: str) -> None:
        self.mode = name
        self._rtl_landing = False
        m = self.model
        if not m.armed:
            return
        if name in HOLD_MODES:
            self._hold_here()
        elif name == "LAND":
            m.control = "land"
        elif name == "RTL":
            sp = [0.0, 0.0, max(float(m.position[2]), 2.0)]
            m.position_setpoint = np.array(sp, dtype=float)
            m.yaw_setpoint = float(m.attitude[2])
            m.control = "position"
        else:
            m.control = "attitude"

    def _follow_mode(self, now: float) -> None:
        m = self.model
        if self.mode == "RTL" and m.armed and not self._rtl_landing:
            if math.hypot(float(m.position[0]), float(m.position[1])) < 0.3:
                self._rtl_landing = True
                m.control = "land"
        if self._was_armed and not m.armed:
            self.statustext(mavlink.MAV_SEVERITY_INFO, "Disarming motors")
        self._was_armed = bool(m.armed)
        if self.position_source == "vision" and self._vision_last is not None \
                and now - self._vision_last > VISION_TIMEOUT_S:
            self.position_source = "gps"
            self.statustext(mavlink.MAV_SEVERITY_WARNING, "EKF3 IMU0 stopped using external nav data")

    # ------------------------------------------------------------ receive

    def _on_message(self, msg: Any) -> None:
        try:
            self._handle(msg)
        except Exception:  # a malformed command must not stop the autopilot
            log.exception("aircraft: failed on %s", msg.get_type())

    def _for_us(self, target_system: int, target_component: int | None = None) -> bool:
        if target_system not in (0, self.sysid):
            return False
        return target_component is None or target_component in (0, self.compid)

    def _handle(self, msg: Any) -> None:
        t = msg.get_type()
        if t == "COMMAND_LONG":
            if self._for_us(msg.target_system, msg.target_component):
                self._command(msg)
        elif t == "SET_MODE":
            if self._for_us(msg.target_system):
                name = COPTER_MODES.get(int(msg.custom_mode))
                if name in SIM_MODES and msg.base_mode & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
                    self._apply_mode(name)
        elif t == "SET_POSITION_TARGET_LOCAL_NED":
            if self._for_us(msg.target_system, msg.target_component):
                self._position_target(msg)
        elif t == "REQUEST_DATA_STREAM":
            if self._for_us(msg.target_system, msg.target_component):
                self._data_stream(int(msg.req_stream_id), float(msg.req_message_rate), bool(msg.start_stop))
        elif t == "PARAM_REQUEST_LIST":
            if self._for_us(msg.target_system, msg.target_component):
                for i, name in enumerate(self.params):
                    self._param_value(name, i)
        elif t == "PARAM_REQUEST_READ":
            if self._for_us(msg.target_system, msg.target_component):
                names = list(self.params)
                pid = msg.param_id if isinstance(msg.param_id, str) else msg.param_id.decode(errors="replace")
                name = names[msg.param_index] if 0 <= msg.param_index < len(names) else pid.rstrip("\x00")
                if name in self.params:
                    self._param_value(name, names.index(name))
        elif t == "PARAM_SET":
            if self._for_us(msg.target_system, msg.target_component):
                pid = msg.param_id if isinstance(msg.param_id, str) else msg.param_id.decode(errors="replace")
                name = pid.split("\x00", 1)[0]
                if name in self.params and math.isfinite(msg.param_value):
                    value = float(msg.param_value)
                    if PARAM_TYPES.get(name, mavlink.MAV_PARAM_TYPE_REAL32) != mavlink.MAV_PARAM_TYPE_REAL32:
                        value = float(round(value))  # ArduPilot stores an integer parameter's cast
                    self.params[name] = value
                    self._apply_param(name, value)
                    self.stats["param_set"] = self.stats.get("param_set", 0) + 1
                    # ArduPilot echoes a set with param_index -1 (65535), as here
                    self._param_value(name, 65535)
        elif t == "MISSION_REQUEST_LIST":
            if self._for_us(msg.target_system, msg.target_component):
                self._send(self.link.mav.mission_count_encode(msg.get_srcSystem(), msg.get_srcComponent(),
                                                              0, msg.mission_type))
        elif t == "TIMESYNC":
            if msg.tc1 == 0:  # a request: answer with our clock, as ArduPilot does
                # the boot clock time_boot_ms counts on (ArduPilot: micros64() * 1000)
                boot_ns = time.monotonic_ns() - int(self._t0 * 1e9)
                self._send(self.link.mav.timesync_encode(max(1, boot_ns), msg.ts1))
        elif t == "VISION_POSITION_ESTIMATE":
            now = time.monotonic()
            self._vision_last = now
            if self.position_source != "vision":
                self.position_source = "vision"
                self.statustext(mavlink.MAV_SEVERITY_INFO, "EKF3 IMU0 is using external nav data")

    def _ack(self, msg: Any, result: int) -> None:
        if result != mavlink.MAV_RESULT_ACCEPTED:
            self.stats["refused"] += 1
        self._send(self.link.mav.command_ack_encode(msg.command, result, 0, 0,
                                                    msg.get_srcSystem(), msg.get_srcComponent()))

    def _command(self, msg: Any) -> None:
        self.stats["commands"] += 1
        try:
            self._command_checked(msg)
        except (ValueError, OverflowError):  # NaN/inf where a number was needed: refuse, like ArduPilot
            self._ack(msg, mavlink.MAV_RESULT_DENIED)

    def _command_checked(self, msg: Any) -> None:
        c = msg.command
        m = self.model
        ok, failed = mavlink.MAV_RESULT_ACCEPTED, mavlink.MAV_RESULT_FAILED
        if c == mavlink.MAV_CMD_DO_SET_MODE:
            name = COPTER_MODES.get(int(msg.param2))
            if not int(msg.param1) & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED or name not in SIM_MODES:
                self.statustext(mavlink.MAV_SEVERITY_WARNING, "Flight mode change failed")
                self._ack(msg, mavlink.MAV_RESULT_DENIED)
                return
            self._apply_mode(name)  # type: ignore[arg-type]
            self._ack(msg, ok)
        elif c == mavlink.MAV_CMD_COMPONENT_ARM_DISARM:
            force = int(round(msg.param2)) == FORCE_MAGIC
            if msg.param1 >= 0.5:
                if m.armed:
                    self._ack(msg, ok)
                elif self.mode not in ARMABLE_MODES and not force:
                    self.statustext(mavlink.MAV_SEVERITY_CRITICAL, "Arm: Mode not armable")
                    self._ack(msg, failed)
                else:
                    m.armed = True
                    self._was_armed = True
                    self._apply_mode(self.mode)
                    self._ack(msg, ok)
            else:
                if not m.armed:
                    self._ack(msg, ok)
                elif not getattr(m, "on_ground", True) and not force:
                    self.statustext(mavlink.MAV_SEVERITY_CRITICAL, "Disarm: vehicle is flying")
                    self._ack(msg, failed)
                else:
                    m.armed = False
                    m.control = "off"
                    self._ack(msg, ok)
        elif c == mavlink.MAV_CMD_NAV_TAKEOFF:
            if self.mode != "GUIDED" or not m.armed:
                self._ack(msg, failed)
                return
            if not math.isfinite(msg.param7):
                raise ValueError("takeoff altitude must be finite")
            alt = max(0.5, float(msg.param7))
            sp = [float(m.position[0]), float(m.position[1]), alt]
            m.position_setpoint = np.array(sp, dtype=float)
            m.control = "position"
            self._ack(msg, ok)
        elif c == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL:
            cls = mavlink.mavlink_map.get(int(msg.param1))
            name = cls.msgname if cls is not None else None
            if name not in DEFAULT_RATES_HZ:
                self._ack(msg, failed)
                return
            us = float(msg.param2)
            if us < 0:
                self.intervals[name] = None
            elif us == 0:
                self.intervals[name] = 1.0 / DEFAULT_RATES_HZ[name]
            else:
                self.intervals[name] = max(us, 1000.0) / 1e6  # at most 1 kHz
            self._next_due.pop(name, None)
            self._ack(msg, ok)
        elif c in (mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES):
            wanted = int(msg.param1) if c == mavlink.MAV_CMD_REQUEST_MESSAGE else \
                mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION
            cls = mavlink.mavlink_map.get(wanted)
            if wanted == mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
                self._ack(msg, ok)
                self._send_autopilot_version()
            elif wanted == mavlink.MAVLINK_MSG_ID_HOME_POSITION:
                self._ack(msg, ok)
                self._send_home()
            elif cls is not None and cls.msgname in DEFAULT_RATES_HZ:
                self._ack(msg, ok)
                self._send_stream(cls.msgname, time.monotonic())
            else:
                self._ack(msg, failed)
        else:
            self._ack(msg, mavlink.MAV_RESULT_UNSUPPORTED)

    def _param_value(self, name: str, index: int) -> None:
        self._send(self.link.mav.param_value_encode(
            name.encode(), self.params[name], PARAM_TYPES.get(name, mavlink.MAV_PARAM_TYPE_REAL32),
            len(self.params), index))

    def _apply_param(self, name: str, value: float) -> None:
        """A parameter the model flies with: WPNAV_ACCEL (cm/s/s), WPNAV_SPEED (cm/s)."""
        setter = getattr(self.model, "set_position_limits", None)
        if setter is None:
            return
        if name == "WPNAV_ACCEL" and value > 0:
            setter(accel_xy_max=value / 100.0)
        elif name == "WPNAV_SPEED" and value > 0:
            setter(speed_xy_max=value / 100.0)

    def _send_home(self) -> None:
        lat, lon, alt = self._global(0.0, 0.0, 0.0)
        self._send(self.link.mav.home_position_encode(lat, lon, alt, 0.0, 0.0, 0.0, [1.0, 0.0, 0.0, 0.0],
                                                      0.0, 0.0, 0.0))

    def _send_autopilot_version(self) -> None:
        caps = (mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2 | mavlink.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
                | mavlink.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
                | mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_INT)
        version = (4 << 24) | (5 << 16) | (7 << 8) | 255  # 4.5.7 official
        self._send(self.link.mav.autopilot_version_encode(
            caps, version, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8, 0x1209, 0x5740, 1))

    def _data_stream(self, stream_id: int, rate_hz: float, start: bool) -> None:
        names = tuple(DEFAULT_RATES_HZ) if stream_id == mavlink.MAV_DATA_STREAM_ALL else \
            STREAM_GROUPS.get(stream_id, ())
        for name in names:
            if name == "HEARTBEAT":
                continue
            self.intervals[name] = 1.0 / rate_hz if start and rate_hz > 0 else None
            self._next_due.pop(name, None)

    def _position_target(self, msg: Any) -> None:
        m = self.model
        if self.mode != "GUIDED" or not m.armed:
            return  # ArduPilot ignores targets outside GUIDED
        if msg.coordinate_frame != mavlink.MAV_FRAME_LOCAL_NED:
            return
        mask = int(msg.type_mask)
        if mask & 0b111:
            return  # velocity/acceleration-only targets are not simulated
        vals = (msg.x, msg.y, msg.z, msg.yaw)
        if not all(math.isfinite(v) for v in vals):
            return
        self.stats["set_position_target"] += 1
        m.position_setpoint = np.array(ned_to_enu(float(msg.x), float(msg.y), float(msg.z)), dtype=float)
        if not mask & 1024:
            m.yaw_setpoint = attitude_frd_to_flu(0.0, 0.0, float(msg.yaw))[2]
        m.control = "position"
