"""Flight commands built from the vehicle service's primitives: takeoff, land, RTL, hold, kill.

Each is a short sequence of COMMAND_LONG/mode changes the autopilot confirms (ack, then the
heartbeat), answered with one `CommandResult`. When the autopilot refuses, the answer carries its
reasons: the STATUSTEXTs (warning or worse) it sent around the refusal, e.g. "Arm: Need Position
Estimate" (ArduPilot explains refusals only that way; the COMMAND_ACK says just FAILED).

- takeoff: GUIDED, arm if needed, MAV_CMD_NAV_TAKEOFF, then wait until the altitude is reached.
  A landed ArduCopter in GUIDED lifts off only this way (a position target on the ground does
  nothing). ArduPilot resets the mode once at boot ("ArduPilot Ready"): a GUIDED set before that
  is lost, so the mode is checked, and re-asserted once, after arming.
- land / rtl: the LAND / RTL mode (the autopilot disarms after touching down).
- hold: BRAKE, else LOITER, else POSHOLD: the first mode the autopilot accepts.
- kill: forced disarm (COMPONENT_ARM_DISARM param2 = 21196), only with confirm=True.
- arm / mode: the service's own, their refusals with the reasons too.
"""

from __future__ import annotations

import asyncio
import math
import time
from collections import deque
from typing import TYPE_CHECKING, Any

from groundstation.core.messages import (
    ArmCommand,
    CommandResult,
    GotoCommand,
    HoldCommand,
    KillCommand,
    LandCommand,
    RtlCommand,
    SetModeCommand,
    StatusText,
    TakeoffCommand,
)
from groundstation.devices.mavlink.link import mavlink

if TYPE_CHECKING:
    from groundstation.vehicle.service import VehicleService

TAKEOFF_MIN_ALT_M = 0.3
TAKEOFF_MAX_ALT_M = 120.0
AIRBORNE_M = 0.5  # an armed vehicle higher than this is flying: takeoff becomes a climb (goto)
HOLD_MODES = ("BRAKE", "LOITER", "POSHOLD")
REASON_WAIT_S = 0.3  # how long to wait for the STATUSTEXT explaining a refusal
POSITION_FRESH_S = 1.0


def _alt_tolerance(alt_m: float) -> float:
    """How close to the target counts as there (ArduPilot's takeoff ends a little short)."""
    return max(0.2, 0.05 * alt_m)


class FlightCommands:
    """The `cmd/vehicle/{takeoff,land,rtl,hold,kill}` handlers over one `VehicleService`."""

    def __init__(self, svc: VehicleService) -> None:
        self.svc = svc
        self.bus = svc.bus
        self._texts: deque[tuple[float, int, str]] = deque(maxlen=64)
        self._new_text = asyncio.Event()
        self.bus.listen("vehicle/statustext", self._on_text)

    # ------------------------------------------------------------ the autopilot's reasons

    def _on_text(self, topic: str, msg: Any) -> None:
        if isinstance(msg, StatusText):
            self._texts.append((time.monotonic(), msg.severity, msg.text))
            self._new_text.set()
            self._new_text = asyncio.Event()

    def reasons_since(self, t0: float) -> list[str]:
        """Distinct STATUSTEXTs of severity warning or worse heard since monotonic `t0`."""
        out: list[str] = []
        for t, sev, text in self._texts:
            if t >= t0 and sev <= mavlink.MAV_SEVERITY_WARNING and text and text not in out:
                out.append(text)
        return out

    async def _with_reasons(self, res: CommandResult, t0: float, what: str | None) -> CommandResult:
        """A refusal with the autopilot's STATUSTEXT reasons in its detail and data."""
        if res.ok:
            return res
        reasons = self.reasons_since(t0)
        if not reasons and res.status == "refused":
            try:
                await asyncio.wait_for(self._new_text.wait(), REASON_WAIT_S)
            except TimeoutError:
                pass
            reasons = self.reasons_since(t0)
        detail = f"{what}: {res.detail}" if what else res.detail
        if reasons:
            detail += " (" + "; ".join(reasons) + ")"
        return CommandResult(False, res.status, detail, data={**res.data, "reasons": reasons})

    # ------------------------------------------------------------ helpers

    def altitude_m(self) -> float | None:
        """Height above the local origin (ENU z), from the freshest position the autopilot sent."""
        lp = self.bus.latest("vehicle/local_position")
        age = self.bus.age_s("vehicle/local_position")
        if lp is not None and age is not None and age <= POSITION_FRESH_S and math.isfinite(lp.z):
            return float(lp.z)
        gp = self.bus.latest("vehicle/global_position")
        age = self.bus.age_s("vehicle/global_position")
        if gp is not None and age is not None and age <= POSITION_FRESH_S and math.isfinite(gp.relative_alt_m):
            return float(gp.relative_alt_m)
        return None

    def _mode(self) -> str | None:
        hb = self.svc.last_heartbeat
        return hb.mode if hb is not None else None

    def _armed(self) -> bool:
        hb = self.svc.last_heartbeat
        return bool(hb is not None and hb.armed)

    async def _guided(self, t0: float) -> CommandResult:
        res = await self.svc.set_mode(SetModeCommand("GUIDED"))
        return await self._with_reasons(res, t0, "GUIDED")

    # ------------------------------------------------------------ takeoff

    async def takeoff(self, cmd: TakeoffCommand) -> CommandResult:
        alt = cmd.alt_m
        if isinstance(alt, bool) or not isinstance(alt, int | float) or not math.isfinite(alt) \
                or not TAKEOFF_MIN_ALT_M <= alt <= TAKEOFF_MAX_ALT_M:
            return CommandResult(False, "invalid", f"takeoff: alt_m must be a number in "
                                 f"[{TAKEOFF_MIN_ALT_M:g}, {TAKEOFF_MAX_ALT_M:g}] m, got {alt!r}")
        timeout_s = cmd.timeout_s
        if not isinstance(timeout_s, int | float) or not math.isfinite(timeout_s) or timeout_s <= 0:
            return CommandResult(False, "invalid", f"takeoff: timeout_s must be positive, got {timeout_s!r}")
        bad = self.svc._unavailable()
        if bad is not None:
            return bad
        alt = float(alt)
        t0 = time.monotonic()
        steps: list[str] = []
        res = await self._guided(t0)
        if not res.ok:
            return res
        steps.append("GUIDED")
        here = self.altitude_m()
        if self._armed() and here is not None and here > AIRBORNE_M:
            return await self._climb(alt, timeout_s, steps)
        if not self._armed():
            res = await self._with_reasons(await self.svc.arm(ArmCommand(True)), t0, "arming refused")
            if not res.ok:
                return res
            steps.append("armed")
        if self._mode() != "GUIDED":
            # the boot-time mode reset (or a pilot) took GUIDED away: assert it once more
            res = await self._guided(t0)
            if not res.ok:
                return res
            steps.append("GUIDED again")
        t1 = time.monotonic()
        res = await self.svc.command_long(mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, alt)
        res = await self._with_reasons(res, t1, "takeoff refused")
        if not res.ok:
            return res
        steps.append("NAV_TAKEOFF")
        return await self._wait_altitude(alt, timeout_s, steps, t1)

    async def _climb(self, alt: float, timeout_s: float, steps: list[str]) -> CommandResult:
        """Already flying: a GUIDED position target straight above, then the same wait."""
        lp = self.bus.latest("vehicle/local_position")
        x, y = (float(lp.x), float(lp.y)) if lp is not None else (0.0, 0.0)
        t1 = time.monotonic()
        res = await self.svc.goto(GotoCommand(x, y, alt))
        if not res.ok:
            return await self._with_reasons(res, t1, "climb refused")
        steps.append("already flying: goto")
        return await self._wait_altitude(alt, timeout_s, steps, t1)

    async def _wait_altitude(self, alt: float, timeout_s: float, steps: list[str],
                             t1: float) -> CommandResult:
        tol = _alt_tolerance(alt)
        deadline = time.monotonic() + timeout_s
        with self.bus.subscribe("vehicle/local_position", "vehicle/global_position",
                                "vehicle/heartbeat", maxsize=8) as sub:
            while True:
                here = self.altitude_m()
                if here is not None and here >= alt - tol:
                    return CommandResult(True, "accepted", f"at {here:.2f} m (target {alt:g} m)",
                                         data={"alt_m": here, "target_m": alt, "steps": steps})
                hb = self.svc.last_heartbeat
                if hb is not None and (not hb.armed or hb.mode != "GUIDED"):
                    why = "disarmed" if not hb.armed else f"mode changed to {hb.mode}"
                    res = CommandResult(False, "refused", f"{why} during the climb"
                                        + (f" at {here:.2f} m" if here is not None else ""))
                    return await self._with_reasons(res, t1, "takeoff aborted")
                left = deadline - time.monotonic()
                if left <= 0:
                    shown = "unknown" if here is None else f"{here:.2f} m"
                    return CommandResult(False, "timeout", f"takeoff: {alt:g} m not reached in "
                                         f"{timeout_s:g} s (altitude {shown})",
                                         data={"alt_m": here, "target_m": alt, "steps": steps})
                try:
                    await asyncio.wait_for(sub.get(), min(left, 0.5))
                except TimeoutError:
                    pass

    # ------------------------------------------------------------ arm and mode, with the reasons

    async def arm(self, cmd: ArmCommand) -> CommandResult:
        """`VehicleService.arm`, its refusals with the autopilot's STATUSTEXT reasons."""
        t0 = time.monotonic()
        return await self._with_reasons(await self.svc.arm(cmd), t0, None)

    async def set_mode(self, cmd: SetModeCommand) -> CommandResult:
        """`VehicleService.set_mode`, its refusals with the autopilot's STATUSTEXT reasons."""
        t0 = time.monotonic()
        return await self._with_reasons(await self.svc.set_mode(cmd), t0, None)

    # ------------------------------------------------------------ land, rtl, hold, kill

    async def _set(self, mode: str) -> CommandResult:
        t0 = time.monotonic()
        return await self._with_reasons(await self.svc.set_mode(SetModeCommand(mode)), t0, mode)

    async def land(self, cmd: LandCommand) -> CommandResult:
        return await self._set("LAND")

    async def rtl(self, cmd: RtlCommand) -> CommandResult:
        return await self._set("RTL")

    async def hold(self, cmd: HoldCommand) -> CommandResult:
        tried: list[str] = []
        res = CommandResult(False, "refused", "no hold mode tried")
        for mode in HOLD_MODES:
            res = await self._set(mode)
            if res.ok or res.status != "refused":
                break
            tried.append(res.detail)
        if res.ok and tried:
            return CommandResult(True, "accepted", res.detail + " (refused: " + "; ".join(tried) + ")",
                                 data={**res.data, "refused": tried})
        return res

    async def kill(self, cmd: KillCommand) -> CommandResult:
        if cmd.confirm is not True:
            return CommandResult(False, "invalid", "kill stops the motors, flying or not: "
                                 "send confirm=true to do it")
        t0 = time.monotonic()
        res = await self.svc.arm(ArmCommand(False, force=True))
        res = await self._with_reasons(res, t0, "kill")
        if res.ok:
            return CommandResult(True, "accepted", "motors stopped (forced disarm)", data=res.data)
        return res
