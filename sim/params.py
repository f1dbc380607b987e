"""Every constant of the simulated aerial manipulator, with where its value comes from.

Sources, cited per field:

- [paper] "Variable Stiffness Link for long-reach aerial manipulation" (the VSL paper;
  docs/model.md gives its reference): UAV 5.4 kg with two 6S packs, VSL 1 m and 1.2 kg, LiCAS A1 2 kg,
  2 kg weight plate, 600 g box, 7.8 s flexible <-> rigid transition, and its one-axis
  model (section MODELING) with K_c ~= K_p J, D_c ~= K_d J.
- [ardupilot] ArduPilot Copter 4.x parameter defaults (ATC_*, PSC_*, ANGLE_MAX, LAND_SPEED).
- [estimate] our own estimate, with the reasoning next to it; these are the numbers to
  replace with identified values once flight logs exist.

Everything is SI (kg, m, s, N, rad) unless the name says otherwise.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

G = 9.80665  # standard gravity, m/s^2


@dataclass(frozen=True, slots=True)
class UavParams:
    """The Tarot X4 quadrotor (airframe, battery, avionics), without the VSL."""

    mass_kg: float = 5.4  # [paper] "total weight of the vehicle, including two 6S batteries"
    # [estimate] Tarot X4 (960 mm wheelbase): 4 motor+prop+arm-end masses of ~0.28 kg at
    # 0.48 m from the centre (0.34 m from the roll/pitch axes in X layout) give 0.13 kg m^2,
    # the hub, packs and avionics (~4.3 kg within ~0.15 m) add ~0.04 -> 0.17; yaw sees the
    # full 0.48 m arm: 0.26 + hub 0.06 -> 0.32.
    inertia_xx: float = 0.17
    inertia_yy: float = 0.17
    inertia_zz: float = 0.32
    # [estimate] linear translational drag of a 1 m quad frame at lab speeds (< 2 m/s):
    # 0.5 * rho * Cd * A * v with A ~ 0.25 m^2, Cd ~ 1.1 linearised around 1.5 m/s -> ~0.25.
    drag_n_per_m_s: float = 0.25
    # [estimate] 15" props on Tarot 4114 motors at 6S: ~4.9 kgf = 48.5 N max thrust per motor
    # (thrust/weight ~2.3 with 8.6 kg all up), arm 0.48 m -> 0.34 m lever about roll/pitch.
    motor_max_thrust_n: float = 48.5
    roll_lever_m: float = 0.34
    rotor_radius_m: float = 0.19  # [estimate] 15 inch propellers


@dataclass(frozen=True, slots=True)
class VslParams:
    """The Variable Stiffness Link and the paper's coupling constants."""

    length_m: float = 1.0  # [paper] "a 1m-long custom-built element"
    mass_kg: float = 1.2  # [paper] "total weight of the assembly ... is 1.2 kg"
    transition_s: float = 7.8  # [paper] "Transition time between stiffness states is approximately 7.8s"
    # [paper's model, value from the LiCAS A1 literature] swing damping of the pendulum,
    # c_p: ~1.3 N m s/rad for the A1 swinging on a 1 m bar.
    c_p: float = 1.3
    # [estimate] k_max: rigid mode = "maximum safe twist before material saturation". The
    # PETG vertebrae are pressed together by the twisted ropes; a 1 m rod of that kind bends
    # a few cm at the tip under a ~20 N side load: 20 N m / 600 N m/rad = 0.033 rad = 3.3 cm.
    # 600 is 30x the attitude loop's K_c and 25x m_p g l, so sigma = 1 makes alpha ~ theta
    # (the paper's rigid behaviour) while the UAV/link relative mode stays at ~10 Hz.
    k_max: float = 600.0
    # [estimate] c_max: rope/vertebra friction is lossy; a damping ratio of ~0.3 on that
    # relative mode (mu = J m l^2 / (J + m l^2) ~ 0.16 kg m^2): 2 * 0.3 * sqrt(600 * 0.16) ~ 6.
    c_max: float = 6.0
    # The link hangs from the UAV's centre of mass ([paper] "attached at the CoM").
    attach_offset_z_m: float = 0.0

    @property
    def tip_inertia_equiv_kg(self) -> float:
        """Tip mass with the same pendulum inertia as the uniform link: m l^2 / 3 -> m / 3."""
        return self.mass_kg / 3.0

    @property
    def tip_gravity_equiv_kg(self) -> float:
        """Tip mass with the same gravity torque as the uniform link: m g l / 2 -> m / 2."""
        return self.mass_kg / 2.0


@dataclass(frozen=True, slots=True)
class PayloadParams:
    """Masses hung at the VSL tip."""

    licas_kg: float = 2.0  # [paper] LiCAS A1 "weighs approximately 2 kg, including its batteries"
    plate_kg: float = 2.0  # [paper] "A 2kg weight plate is attached to the tip"
    box_kg: float = 0.6  # [paper] "transport a 600 g box"
    empty_box_kg: float = 0.2  # [estimate] the empty cardboard box of the fan experiment


@dataclass(frozen=True, slots=True)
class AttitudeGains:
    """ArduPilot's attitude controller, reduced to the paper's virtual spring-damper.

    ArduPilot runs an angle P loop (ATC_ANG_*_P, 1/s) around a rate PID whose output is a
    normalised actuator command; `torque_per_unit_n_m` converts that to torque. Closing the
    cascade's P terms gives J th'' = tau_u (RAT_P (ANG_P (th_sp - th) - th')), i.e. the paper's
    K_c = K_p J and D_c = K_d J with K_d = RAT_P tau_u / J and K_p = ANG_P K_d: J cancels,
    K_c = ANG_P RAT_P tau_u and D_c = RAT_P tau_u.

    The rate loop's integrator (RAT_I) adds tau_u RAT_I (ANG_P int(th_sp - th) - th): stiffness
    tau_u RAT_I, and an integral of the angle error that, for an oscillation at omega, acts as
    -ANG_P RAT_I tau_u / omega^2 of damping. The paper's model has no integrator state, so it is
    folded into K_c and D_c at `i_fold_hz`, the band of the UAV + link modes (0.4-0.55 Hz) that
    the comparison with the real ArduCopter measures (docs/comparison.md section 3: without it
    the rigid link's rocking rang at 0.38 Hz against ArduCopter's 0.55 Hz). RAT_D acts on the
    angular acceleration (an added inertia of RAT_D tau_u = 0.12 kg m^2); the paper's model has
    no such term, so it is left out (kept here for the record).
    """

    ang_rll_p: float = 4.5  # [ardupilot] ATC_ANG_RLL_P
    ang_pit_p: float = 4.5  # [ardupilot] ATC_ANG_PIT_P
    rat_rll_p: float = 0.135  # [ardupilot] ATC_RAT_RLL_P
    rat_pit_p: float = 0.135  # [ardupilot] ATC_RAT_PIT_P
    rat_rll_i: float = 0.135  # [ardupilot] ATC_RAT_RLL_I
    rat_pit_i: float = 0.135  # [ardupilot] ATC_RAT_PIT_I
    rat_rll_d: float = 0.0036  # [ardupilot] ATC_RAT_RLL_D (not in the paper's model)
    ang_yaw_p: float = 4.5  # [ardupilot] ATC_ANG_YAW_P
    # [estimate] where the integrator is folded in: the UAV + link modes, fitted to ArduCopter
    # SITL's (docs/comparison.md section 3); 0 leaves RAT_I out
    i_fold_hz: float = 0.45
    # [estimate] roll/pitch torque per unit of mixer output: 4 motors x 0.5 (X mixer factor)
    # x 48.5 N x 0.34 m = 33 N m (sim/motors.py, the motor model ArduCopter SITL flies, agrees).
    # The rigid-link behaviour is sensitive to it (docs/model.md).
    torque_per_unit_n_m: float = 33.0
    # [estimate] yaw authority comes from rotor drag and is poorly known; the yaw rate loop is
    # taken 4x faster than the yaw angle loop (critically damped), as tuned Copters behave.
    yaw_rate_bandwidth: float = 18.0

    def _fold(self, ang_p: float, rat_p: float, rat_i: float) -> tuple[float, float]:
        tau = self.torque_per_unit_n_m
        if self.i_fold_hz <= 0.0:
            return ang_p * rat_p * tau, rat_p * tau
        w2 = (2.0 * math.pi * self.i_fold_hz) ** 2
        return (ang_p * rat_p + rat_i) * tau, (rat_p - ang_p * rat_i / w2) * tau

    @property
    def k_c(self) -> float:
        """Virtual attitude stiffness K_c, N m/rad (roll)."""
        return self._fold(self.ang_rll_p, self.rat_rll_p, self.rat_rll_i)[0]

    @property
    def d_c(self) -> float:
        """Virtual attitude damping D_c, N m s/rad (roll)."""
        return self._fold(self.ang_rll_p, self.rat_rll_p, self.rat_rll_i)[1]

    @property
    def k_c_pitch(self) -> float:
        return self._fold(self.ang_pit_p, self.rat_pit_p, self.rat_pit_i)[0]

    @property
    def d_c_pitch(self) -> float:
        return self._fold(self.ang_pit_p, self.rat_pit_p, self.rat_pit_i)[1]


@dataclass(frozen=True, slots=True)
class PositionGains:
    """ArduPilot's position controller (PSC) and limits, as used in LOITER / GUIDED."""

    posxy_p: float = 1.0  # [ardupilot] PSC_POSXY_P, (m/s)/m
    velxy_p: float = 2.0  # [ardupilot] PSC_VELXY_P, (m/s^2)/(m/s)
    velxy_i: float = 1.0  # [ardupilot] PSC_VELXY_I
    velxy_imax: float = 10.0  # [ardupilot] PSC_VELXY_IMAX 1000 cm/s^2
    velxy_d: float = 0.25  # [ardupilot] PSC_VELXY_D (ArduCopter SITL of 2025 reports 0.25)
    velxy_d_filt_hz: float = 5.0  # [ardupilot] PSC_VELXY_FLTD
    speed_xy_max: float = 5.0  # [ardupilot] WPNAV_SPEED 500 cm/s (Copter <= 4.3)
    # the kinematic target a position setpoint is shaped into (dynamics.shape_target), as
    # GUIDED's AC_PosControl does: ArduCopter's defaults
    accel_xy_max: float = 2.5  # [ardupilot] WPNAV_ACCEL 250 cm/s^2
    jerk_xy_max: float = 5.0  # [ardupilot] PSC_JERK_XY 5 m/s^3
    angle_max: float = math.radians(30.0)  # [ardupilot] ANGLE_MAX 3000 cdeg
    posz_p: float = 1.0  # [ardupilot] PSC_POSZ_P
    velz_p: float = 5.0  # [ardupilot] PSC_VELZ_P
    velz_i: float = 0.0  # [estimate] no velocity I: the acceleration integrator below removes offsets
    # [estimate] stands for PSC_ACCZ_I and hover-throttle learning: an integrator on the
    # vertical acceleration error, so a payload picked up in flight is carried within ~2 s.
    accz_i: float = 2.0
    accz_max: float = 5.0  # [estimate] PSC_ACCZ_P/throttle limits, m/s^2 either way
    speed_up_max: float = 2.5  # [ardupilot] PILOT_SPEED_UP 250 cm/s
    speed_dn_max: float = 1.5  # [ardupilot] PILOT_SPEED_DN 150 cm/s (0 -> PILOT_SPEED_UP)
    land_speed: float = 0.5  # [ardupilot] LAND_SPEED 50 cm/s


@dataclass(frozen=True, slots=True)
class BatteryParams:
    """Two 6S packs; drained by momentum-theory hover power."""

    capacity_wh: float = 2 * 22.2 * 5.2  # [estimate] 2 x 6S 5200 mAh at 22.2 V nominal
    # [estimate] figure of merit x motor/ESC efficiency: ideal power / electrical power.
    efficiency: float = 0.5
    avionics_w: float = 15.0  # [estimate] Pixhawk, Raspberry Pi, radios, LiCAS electronics
    air_density: float = 1.225  # ISA sea level, kg/m^3


@dataclass(frozen=True, slots=True)
class SimParams:
    """All the parameters of the full simulator (`sim.dynamics.FullModel`)."""

    uav: UavParams = field(default_factory=UavParams)
    vsl: VslParams = field(default_factory=VslParams)
    payload: PayloadParams = field(default_factory=PayloadParams)
    attitude: AttitudeGains = field(default_factory=AttitudeGains)
    position: PositionGains = field(default_factory=PositionGains)
    battery: BatteryParams = field(default_factory=BatteryParams)
    g: float = G
    hover_z_m: float = 2.0  # start="air": hovering at 2 m (the lab's working height)

    def paper(self, payload_kg: float | None = None) -> PaperParams:
        """The paper's one-axis parameters (roll axis) for a tip mass.

        Args:
            payload_kg: mass at the tip; default the 2 kg weight plate. The VSL's own mass
                is added as its inertia-equivalent tip mass (m_link / 3), so 0 is allowed.
        """
        m = self.payload.plate_kg if payload_kg is None else payload_kg
        return PaperParams(
            J=self.uav.inertia_xx, Dc=self.attitude.d_c, Kc=self.attitude.k_c,
            m_p=m + self.vsl.tip_inertia_equiv_kg, l=self.vsl.length_m, c_p=self.vsl.c_p,
            k_max=self.vsl.k_max, c_max=self.vsl.c_max, g=self.g,
        )


@dataclass(frozen=True, slots=True)
class PaperParams:
    """The paper's one-axis coupled model, eq. (MODELING):

    J th'' + (Dc + cs) th' + (Kc + ks) th = ks al + cs al' + tau_w
    m_p l^2 al'' + (c_p + cs) al' + (m_p g l + ks) al = ks th + cs th' + tau_d
    with ks = sigma k_max, cs = sigma c_max. Defaults: `SimParams().paper()`.
    """

    J: float = 0.17  # UavParams.inertia_xx
    # AttitudeGains.d_c = 1.947 and .k_c = 24.50: the P terms with the rate loop's I folded in at 0.45 Hz
    Dc: float = (0.135 - 4.5 * 0.135 / (2.0 * math.pi * 0.45) ** 2) * 33.0
    Kc: float = (4.5 * 0.135 + 0.135) * 33.0
    m_p: float = 2.0 + 1.2 / 3.0  # 2 kg plate + the VSL's inertia-equivalent tip mass
    l: float = 1.0  # noqa: E741  (the paper's symbol)
    c_p: float = 1.3
    k_max: float = 600.0
    c_max: float = 6.0
    g: float = G

    def as_dict(self) -> dict[str, float]:
        """The nine parameters by their paper names (the trace's `# params:` line)."""
        return {"J": self.J, "Dc": self.Dc, "Kc": self.Kc, "m_p": self.m_p, "l": self.l,
                "c_p": self.c_p, "k_max": self.k_max, "c_max": self.c_max, "g": self.g}

    def validate(self) -> None:
        """Raise ValueError unless every parameter is finite and physically meaningful."""
        for name, value in self.as_dict().items():
            if not math.isfinite(value):
                raise ValueError(f"PaperParams.{name} is not finite: {value!r}")
        for name in ("J", "m_p", "l", "g"):
            if getattr(self, name) <= 0.0:
                raise ValueError(f"PaperParams.{name} must be > 0, got {getattr(self, name)!r}")
        for name in ("Dc", "Kc", "c_p", "k_max", "c_max"):
            if getattr(self, name) < 0.0:
                raise ValueError(f"PaperParams.{name} must be >= 0, got {getattr(self, name)!r}")
