"""Motors and propellers of the paper's quadrotor: ESC PWM in, thrust and body torques out.

For the real ArduCopter flying our physics (sim/sitl_backend.py): its mixer writes one PWM per
motor, this turns them into the total thrust and the roll/pitch/yaw torques that
`FullModel.set_external` takes.

- Layout: ArduPilot's quad X (FRAME_CLASS 1, FRAME_TYPE 1), servo outputs 1-4 = motors 1-4:
  1 front-right CCW, 2 back-left CCW, 3 front-left CW, 4 back-right CW; each `arm_xy_m` off the
  centre along both body axes (the 0.48 m arms of a 960 mm frame at 45 degrees).
- Static thrust curve: ArduPilot's own model of it (AP_MotorsMulticopter), so its
  linearisation inverts ours exactly when the parameter file (sim/sitl_copter.parm) carries the
  same numbers: with a = (pwm - 1000) / 1000, the ESC starts turning the prop at `spin_min`
  and reaches full thrust at `spin_max`; in between u = (a - spin_min) / (spin_max - spin_min)
  gives T = T_max ((1 - expo) u + expo u^2).
- Each motor lags its command by a first-order time constant (large props spin up slowly).
- Yaw: each prop's drag torque is `yaw_per_thrust_m` x its thrust, against its rotation; a CCW
  prop turns the frame clockwise seen from above (ArduPilot's yaw factor +1, FRD yaw +).

The numbers are [estimate]s like sim/params.py's (same motor: 48.5 N at full throttle).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

from groundstation.sim.params import SimParams


@dataclass(frozen=True, slots=True)
class MotorParams:
    max_thrust_n: float = 48.5  # per motor: UavParams.motor_max_thrust_n
    arm_xy_m: float = 0.34  # UavParams.roll_lever_m: 0.48 m arm at 45 degrees
    expo: float = 0.65  # [ardupilot] MOT_THST_EXPO default: thrust ~ a mix of u and u^2
    spin_min: float = 0.15  # [ardupilot] MOT_SPIN_MIN: the ESC output where thrust begins
    spin_max: float = 0.95  # [ardupilot] MOT_SPIN_MAX
    pwm_min: float = 1000.0  # [ardupilot] MOT_PWM_MIN / RC defaults
    pwm_max: float = 2000.0
    time_constant_s: float = 0.05  # [estimate] 15" props on 4114 motors
    yaw_per_thrust_m: float = 0.016  # [estimate] drag torque / thrust of a 15" prop


# (x forward, y right) in units of the arm offset, and the yaw sense (+1 CCW prop) per motor
QUAD_X: tuple[tuple[float, float, float], ...] = (
    (1.0, 1.0, 1.0),    # 1 front-right, CCW
    (-1.0, -1.0, 1.0),  # 2 back-left, CCW
    (1.0, -1.0, -1.0),  # 3 front-left, CW
    (-1.0, 1.0, -1.0),  # 4 back-right, CW
)


def thrust_fraction(pwm: float, p: MotorParams) -> float:
    """Static thrust of one motor at `pwm` microseconds, as a fraction of its maximum."""
    if not math.isfinite(pwm):
        return 0.0
    a = (pwm - p.pwm_min) / (p.pwm_max - p.pwm_min)
    u = (a - p.spin_min) / (p.spin_max - p.spin_min)
    u = 0.0 if u < 0.0 else 1.0 if u > 1.0 else u
    return (1.0 - p.expo) * u + p.expo * u * u


def hover_throttle(mass_kg: float, p: MotorParams | None = None, g: float = 9.80665) -> float:
    """ArduPilot's MOT_THST_HOVER for a mass: the thrust fraction that holds it up."""
    p = p or MotorParams()
    return mass_kg * g / (len(QUAD_X) * p.max_thrust_n)


class Quad:
    """Four motors with their lag: `step(pwm, dt)` -> (thrust N, (roll, pitch, yaw) FLU N m)."""

    def __init__(self, params: MotorParams | None = None) -> None:
        self.p = params or MotorParams()
        self.thrust = [0.0] * len(QUAD_X)  # per motor, N

    @classmethod
    def for_sim(cls, sim_params: SimParams | None = None) -> Quad:
        sp = sim_params or SimParams()
        return cls(MotorParams(max_thrust_n=sp.uav.motor_max_thrust_n, arm_xy_m=sp.uav.roll_lever_m))

    def step(self, pwm: Sequence[float], dt: float) -> tuple[float, tuple[float, float, float]]:
        p = self.p
        k = 1.0 - math.exp(-dt / p.time_constant_s) if dt > 0 else 0.0
        roll = pitch = yaw = total = 0.0
        for i, (mx, my, sense) in enumerate(QUAD_X):
            target = p.max_thrust_n * thrust_fraction(float(pwm[i]) if i < len(pwm) else 0.0, p)
            t = self.thrust[i] + (target - self.thrust[i]) * k
            self.thrust[i] = t
            total += t
            # FRD: force (0, 0, -t) at (x, y, 0): torque (-y t, x t, 0); drag torque on z
            roll += -my * p.arm_xy_m * t
            pitch += mx * p.arm_xy_m * t
            yaw += sense * p.yaw_per_thrust_m * t
        return total, (roll, -pitch, -yaw)  # FRD -> FLU

    def spinning(self) -> bool:
        return any(t > 0.0 for t in self.thrust)
