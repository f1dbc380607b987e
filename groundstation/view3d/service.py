"""The viser 3D view: the UAV, the VSL bending with alpha, the LiCAS arms, the tip's trail.

viser runs its own thread and event loop. This module never lets viser call into ours: a
supervised task (`view3d`) reads the bus's latest values on our loop at `rate_hz` and pushes the
scene to viser inside `with server.atomic():` (viser's handle setters are thread-safe: they queue
messages for viser's loop). viser carries no commands: its GUI panel is read-only text.

Geometry (world ENU, body FLU, see docs/frames.md):

- UAV: a body box and a quad "X" frame (arms 0.25 m, rotors 0.12 m radius), posed from
  `vehicle/pose` (else the autopilot's local position, else motion capture) and
  `vehicle/attitude` (else the motion-capture quaternion).
- VSL: `segments` vertebrae from the attachment (`attach_z` below the UAV's centre along body
  -z) over `link_length_m`. The chain leaves the mount along the body's -z axis (clamped) and
  bends at constant curvature so that its chord has the measured deflection alpha, i.e.
  segment i has the heading-frame tilt `theta0 + (i + 1/2)/N * 2 (alpha - theta0)`, theta0 the
  body's own tilt. Coloured blue (sigma 0, flexible) to red (sigma 1, rigid).
- LiCAS A1 at the chain's end, its base frame x forward (UAV heading), y left, z along the
  link (up). Shoulders at y = +-0.14 m. The project's convention (sim/licas.py), the same axes on
  both arms, zero pose = both arms hanging straight down: q1 shoulder pitch about -y (positive
  raises the arm forward), then 0.04 m down; q2 shoulder roll about +x (positive towards +y:
  outwards for the left arm, inwards for the right, hence the right arm's mirrored limits
  -90..+20 deg); q3 about the upper arm's own axis; 0.143 m upper arm; q4 elbow pitch about -y
  (positive bends the forearm forward); 0.132 m forearm:
  `p = P(q1) [(0,0,-0.04) + Rx(q2) Rz(q3) ((0,0,-0.143) + P(q4) (0,0,-0.132))]`.
  Follower joints from `licas/feedback`, the leader's (`teleop/leader`) as thin orange ghost arms.

The geometry is `devices/`'s (`vsl/shape.py`: the chain; `licas/kinematics.py`: the arms;
`frames.py`: the rotations), shared with the recorder's Foxglove scene; the `[view3d]` table
and the colours are in `settings.py` (viser-free). Their names are re-exported here.
"""

from __future__ import annotations

import asyncio
import logging
import math
import time
from collections import deque
from typing import TYPE_CHECKING, Any

import numpy as np

from groundstation.api.security import policy_for
from groundstation.core.config import ConfigError, split_hostport
from groundstation.core.messages import (
    Attitude,
    LeaderSample,
    LicasFeedback,
    LocalPosition,
    MocapPose,
    TipState,
    VehiclePose,
    VslState,
)
from groundstation.dashboard.service import WebSettings
from groundstation.devices.licas.kinematics import A1_SEGMENTS_M as A1_SEGMENTS_M
from groundstation.devices.licas.kinematics import SHOULDER_Y_M as SHOULDER_Y_M
from groundstation.devices.licas.kinematics import arm_points as arm_points
from groundstation.devices.vsl.shape import direction_of as direction_of
from groundstation.devices.vsl.shape import matrix_quat as matrix_quat
from groundstation.devices.vsl.shape import quat_matrix as quat_matrix
from groundstation.devices.vsl.shape import rpy_matrix as rpy_matrix
from groundstation.devices.vsl.shape import tilt_of as tilt_of
from groundstation.devices.vsl.shape import vsl_chain as vsl_chain
from groundstation.view3d.guard import ViewerGuard, bound_clients, refuse_share, start_viser
from groundstation.view3d.settings import ARM_M, BLUE, RED
from groundstation.view3d.settings import View3dSettings as View3dSettings

if TYPE_CHECKING:
    from groundstation.core.station import Station

log = logging.getLogger(__name__)

ROTOR_R_M = 0.12
# A dark scene, as the dashboard, with a ground that is not white: every part reads in software
# WebGL (headless Chromium), where the default white background washed the scene out.
GROUND = (88, 100, 90)  # olive-grey plane: not white, lighter than the sky
GRID_CELL = (120, 136, 122)
GRID_SECTION = (150, 166, 152)
UAV_BODY = (205, 210, 220)
UAV_ARM = (150, 156, 168)
ARMS = (250, 250, 250)  # the follower's arms: thick, white on the dark ground
# viser's own client shows a "Software WebGL rendering detected" notice (orange, never closes by
# itself) over the embedded frame; the dashboard cannot style a cross-origin iframe, so the scene
# carries a style rule for viser's page itself (an HTML element in its GUI panel): the notice
# with viser's orange colour is hidden; the red ones (no WebGL at all, old browser) stay.
HIDE_SOFTWARE_WEBGL_NOTICE = (
    "<style>.mantine-Notification-root[style*='orange'],"
    "[class*='Notification'][style*='--mantine-color-orange']{display:none !important}</style>"
)
# viser's floating panel would sit over a corner of the scene in the dashboard's small frame:
# the view's status line is shown under the frame instead (/api/state view3d.status, issue 28)
HIDE_FLOATING_PANEL = "<style>[data-floating-window]{display:none !important}</style>"


def _loopback(host: str) -> bool:
    return host in ("localhost", "::1") or host.startswith("127.")


def _box_mesh(dx: float, dy: float, dz: float) -> tuple[np.ndarray, np.ndarray]:
    """Vertices (8, 3) and outward triangles (12, 3) of a box centred on the origin."""
    v = np.array([[x, y, z] for x in (-dx / 2, dx / 2) for y in (-dy / 2, dy / 2) for z in (-dz / 2, dz / 2)])
    quads = [(0, 1, 3, 2), (4, 6, 7, 5), (0, 4, 5, 1), (2, 3, 7, 6), (0, 2, 6, 4), (1, 5, 7, 3)]
    faces = [tri for a, b, c, d in quads for tri in ((a, b, c), (a, c, d))]
    return v, np.array(faces, dtype=np.uint32)


def _segments(points: np.ndarray) -> np.ndarray:
    return np.stack([points[:-1], points[1:]], axis=1)


def _finite3(v: Any) -> np.ndarray | None:
    a = np.asarray(v, dtype=float)
    return a if a.shape == (3,) and np.all(np.isfinite(a)) else None


def _finite_q(q: Any) -> tuple[float, ...] | None:
    try:
        t = tuple(float(x) for x in q)
    except (TypeError, ValueError):
        return None
    return t if len(t) == 4 and all(math.isfinite(x) for x in t) else None


# ------------------------------------------------------------------ the scene


class View3d:
    """The viser server and the scene handles of one ground station.

    Args:
        gs: the ground station whose bus is drawn.
        cfg: `[view3d]` settings.
    """

    def __init__(self, gs: Station, cfg: View3dSettings) -> None:
        self.gs = gs
        self.cfg = cfg
        host, port = split_hostport(gs.config.viser, "viser")
        if gs.config.token and not _loopback(host) and not cfg.open_without_token:
            raise ConfigError(
                f"viser: {gs.config.viser} is not a loopback address and viser takes no token: with "
                "a token configured the 3D view is reached through the API's port (/viser/, behind "
                "the token). Keep --viser on 127.0.0.1, or set [view3d] open_without_token = true "
                "to leave it open (docs/security.md)")
        # Host/Origin like the API's, no share tunnel, a bounded number of viewers (guard.py)
        self.guard = ViewerGuard(cfg.max_message_bytes)
        self.server = start_viser(host, port, self.guard, verbose=False)
        real = self.server.get_port()
        web = gs.config.section("web", WebSettings)
        self.guard.policy = policy_for(host, real, allowed_hosts=web.allowed_hosts,
                                       allowed_origins=web.allowed_origins)
        refuse_share(self.server, self.guard)
        bound_clients(self.server, self.guard, cfg.max_clients)
        if port != 0 and real != port:
            self.server.stop()
            raise ConfigError(
                f"viser: port {port} on {host} is busy (viser would have moved to {real}); "
                "stop whatever uses it or pick another with --viser HOST:PORT"
            )
        self.port = real
        self.bind_host = host
        # Whether viser is reachable only from this computer: the page then shows a note to
        # remote viewers; otherwise it embeds the view through the host the page came from.
        self.loopback_only = _loopback(host)
        if not self.loopback_only and gs.config.token:
            log.warning("viser: %s is off loopback and the 3D view takes no token: anyone who "
                        "can reach it sees the scene ([view3d] open_without_token)", gs.config.viser)
        shown = "127.0.0.1" if host in ("0.0.0.0", "", "::") else host
        self.url = f"http://{shown}:{real}/"
        self.updates = 0  # update ticks (at rate_hz)
        self.pushes = 0  # frames sent to viser
        self.skipped = 0  # ticks with nothing new to show
        self.update_ms = 0.0  # the last frame's compute + push, ms (two loop slices)
        self._last_inputs: tuple[Any, ...] | None = None
        self._force = True  # the first frame, and one after each viewer connects
        self._trail: deque[tuple[float, np.ndarray]] = deque()
        self._last_color: tuple[int, int, int] | None = None
        self._build()
        self.server.on_client_connect(self._on_connect)

    def _on_connect(self, _client: Any) -> None:
        self._force = True  # (viser's thread: a flag our loop reads)

    def _build(self) -> None:
        s = self.server.scene
        s.set_up_direction("+z")
        s.add_grid("/ground", width=10.0, height=10.0, cell_size=0.5, section_size=1.0,
                   plane="xy", plane_color=GROUND, plane_opacity=1.0, cell_color=GRID_CELL,
                   section_color=GRID_SECTION, cell_thickness=1.2, section_thickness=1.6,
                   shadow_opacity=0.35)
        s.configure_default_lights(enabled=True, cast_shadow=True)
        # No environment map: viser's default one is decoded in the browser while the scene
        # waits, dark, for seconds (longer on a loaded machine, issue 28). Lights alone light the
        # scene from its first frame; the fill and the sun are as bright as the map made it
        # (the same mean luminance, measured in Debian chromium).
        s.configure_environment_map(None)
        # a sky/ground fill and a sun: the parts keep their colours and their shape on the dark scene
        s.add_light_hemisphere("/light/sky", sky_color=(225, 232, 255), ground_color=(90, 96, 90), intensity=1.6)
        s.add_light_directional("/light/sun", color=(255, 250, 240), intensity=1.2,
                                position=(-3.0, -2.0, 6.0), cast_shadow=False)
        s.add_frame("/world", show_axes=True, axes_length=0.3, axes_radius=0.008)
        self.uav = s.add_frame("/uav", show_axes=False)
        s.add_box("/uav/body", color=UAV_BODY, dimensions=(0.22, 0.14, 0.08))
        s.add_box("/uav/nose", color=(240, 200, 0), dimensions=(0.06, 0.04, 0.03), position=(0.13, 0, 0))
        for k in range(4):
            ang = math.pi / 4 + k * math.pi / 2
            c, sn = math.cos(ang), math.sin(ang)
            wxyz = (math.cos(ang / 2), 0.0, 0.0, math.sin(ang / 2))
            s.add_box(f"/uav/arm{k}", color=UAV_ARM, dimensions=(ARM_M, 0.02, 0.02),
                      position=(c * ARM_M / 2, sn * ARM_M / 2, 0.0), wxyz=wxyz)
            rotor_color = (255, 140, 30) if k in (0, 3) else (175, 180, 190)  # front rotors orange
            s.add_icosphere(f"/uav/rotor{k}", radius=1.0, color=rotor_color, opacity=0.75,
                            scale=(ROTOR_R_M, ROTOR_R_M, 0.006),
                            position=(c * ARM_M, sn * ARM_M, 0.03))
        n = max(1, self.cfg.segments)
        seg = self.cfg.link_length_m / n
        # One batched mesh for all vertebrae: one message per update instead of two per vertebra.
        verts, faces = _box_mesh(0.05, 0.05, seg * 0.8)
        self.vertebrae = s.add_batched_meshes_simple(
            "/vsl", verts, faces, batched_wxyzs=np.tile([1.0, 0, 0, 0], (n, 1)),
            batched_positions=np.zeros((n, 3)), batched_colors=(47, 111, 228), flat_shading=True)
        self.licas = s.add_frame("/licas", show_axes=False)
        s.add_box("/licas/body", color=(200, 200, 210), dimensions=(0.12, 0.32, 0.06), position=(0, 0, 0.03))
        zeros = np.zeros((8, 2, 3))
        self.arms = s.add_line_segments("/licas/arms", zeros, colors=ARMS, thickness=0.025)
        self.ghost = s.add_line_segments("/licas/leader", zeros, colors=(255, 150, 0), thickness=0.008)
        self.tip = s.add_icosphere("/tip", radius=0.03, color=(40, 230, 130))
        self.trail = s.add_line_segments("/trail", np.zeros((1, 2, 3)), colors=(40, 230, 130), thickness=0.006)
        # One read-only status line and no controls (the view carries no commands): a small
        # floating panel that stays out of the way in the dashboard's iframe. (With no GUI at all
        # viser opens its big settings panel instead.)
        self.server.gui.configure_theme(control_layout="floating", control_width="small",
                                        show_logo=False, show_share_button=False, dark_mode=True)
        self.server.gui.add_html(HIDE_SOFTWARE_WEBGL_NOTICE)
        self.server.gui.add_html(HIDE_FLOATING_PANEL)
        self.status = self.server.gui.add_markdown("waiting for data")
        self.status_line = "waiting for data"  # the dashboard shows it under the view
        # A hover at ~2 m with the tip ~1 m lower: frame both from ~2 m away, behind-left and
        # a little above, so the arms are visible even in the dashboard's small frame.
        self.server.initial_camera.position = (-1.45, -1.2, 2.0)
        self.server.initial_camera.look_at = (0.0, 0.0, 1.35)

    # -------------------------------------------------------------- one update

    def _uav_pose(self) -> tuple[np.ndarray, np.ndarray, float]:
        bus = self.gs.bus
        pose: VehiclePose | None = bus.latest("vehicle/pose")
        lpos: LocalPosition | None = bus.latest("vehicle/local_position")
        mocap: MocapPose | None = bus.latest("mocap/uav")
        att: Attitude | None = bus.latest("vehicle/attitude")
        p = None
        if pose is not None:
            p = _finite3(pose.position)
        if p is None and lpos is not None:
            p = _finite3((lpos.x, lpos.y, lpos.z))
        if p is None and mocap is not None:
            p = _finite3(mocap.p)
        if p is None:
            p = np.array([0.0, 0.0, 1.5])
        if att is not None and all(math.isfinite(v) for v in (att.roll, att.pitch, att.yaw)):
            return p, rpy_matrix(att.roll, att.pitch, att.yaw), att.yaw
        if mocap is not None and all(math.isfinite(v) for v in mocap.q):
            r = quat_matrix(mocap.q)
            return p, r, math.atan2(r[1, 0], r[0, 0])
        return p, np.eye(3), 0.0

    _INPUTS = ("vehicle/pose", "vehicle/local_position", "mocap/uav", "vehicle/attitude", "tip/state",
               "vsl/state", "licas/feedback", "teleop/leader", "vehicle/heartbeat")

    def _inputs(self) -> tuple[Any, ...]:
        latest = self.gs.bus.latest
        return tuple(latest(t) for t in self._INPUTS)

    def due(self) -> bool:
        """Whether an update would show anything new: some input changed (or a viewer just
        connected). Cheap: identity checks of the bus's latest values."""
        if self._force or self._last_inputs is None:
            return True
        return not all(a is b for a, b in zip(self._inputs(), self._last_inputs, strict=True))

    def compute(self) -> dict[str, Any]:
        """One frame of the scene from the bus's latest values (pure computation, no viser)."""
        bus = self.gs.bus
        self._last_inputs = self._inputs()
        p, body, yaw = self._uav_pose()
        tip: TipState | None = bus.latest("tip/state")
        alpha = None
        if tip is not None and all(math.isfinite(a) for a in tip.alpha):
            alpha = (float(tip.alpha[0]), float(tip.alpha[1]))
        points, rots = vsl_chain(p, body, yaw, alpha, self.cfg)
        vs: VslState | None = bus.latest("vsl/state")
        sigma = vs.sigma if vs is not None and math.isfinite(vs.sigma) else 0.0
        sigma = min(1.0, max(0.0, sigma))
        mix = BLUE + (RED - BLUE) * sigma
        color = (int(mix[0]), int(mix[1]), int(mix[2]))
        fb: LicasFeedback | None = bus.latest("licas/feedback")
        leader: LeaderSample | None = bus.latest("teleop/leader")
        qf = (_finite_q(fb.q_left), _finite_q(fb.q_right)) if fb else (None, None)
        ql = (_finite_q(leader.q_left), _finite_q(leader.q_right)) if leader else (None, None)
        now = time.monotonic()
        measured_tip = _finite3(tip.position) if tip is not None else None
        self._trail.append((now, measured_tip if measured_tip is not None else points[-1]))
        while self._trail and now - self._trail[0][0] > self.cfg.trail_s:
            self._trail.popleft()
        ghost = ql[0] is not None or ql[1] is not None
        return {
            "p": p, "wxyz": matrix_quat(body), "mid": (points[:-1] + points[1:]) / 2,
            "rots": np.array([matrix_quat(r) for r in rots]), "color": color, "end": points[-1],
            "base_wxyz": matrix_quat(rots[-1]), "arms": self._arms(qf), "ghost": ghost,
            "ghost_pts": self._arms(ql) if ghost else None, "tip": self._trail[-1][1],
            "trail": (_segments(np.array([x for _, x in self._trail]))
                      if self.updates % 3 == 0 and len(self._trail) > 1 else None),
            "status": self._status_text(sigma, alpha) if self.updates % 10 == 0 else None,
        }

    def push(self, f: dict[str, Any]) -> None:
        """Send one computed frame to viser, in one atomic batch (its thread sends it)."""
        self._force = False
        with self.server.atomic():
            self.uav.position = f["p"]
            self.uav.wxyz = f["wxyz"]
            self.vertebrae.batched_positions = f["mid"]
            self.vertebrae.batched_wxyzs = f["rots"]
            if f["color"] != self._last_color:
                self.vertebrae.batched_colors = np.tile(np.array(f["color"], dtype=np.uint8), (len(f["rots"]), 1))
                self._last_color = f["color"]
            self.licas.position = f["end"]
            self.licas.wxyz = f["base_wxyz"]
            self.arms.points = f["arms"]
            self.ghost.visible = f["ghost"]
            if f["ghost"]:
                self.ghost.points = f["ghost_pts"]
            self.tip.position = f["tip"]
            if f["trail"] is not None:
                self.trail.points = f["trail"]
            if f["status"] is not None:
                self.status.content = self.status_line = f["status"]
        self.pushes += 1

    def update(self) -> None:
        """Compute and push one frame of the scene (called from our loop)."""
        t0 = time.perf_counter()
        self.push(self.compute())
        self.updates += 1
        self.update_ms = (time.perf_counter() - t0) * 1e3

    @staticmethod
    def _arms(q: tuple[tuple[float, ...] | None, tuple[float, ...] | None]) -> np.ndarray:
        left = arm_points(q[0] or (0.0,) * 4, +1)
        right = arm_points(q[1] or (0.0,) * 4, -1)
        return np.concatenate([_segments(left), _segments(right)])

    def _status_text(self, sigma: float, alpha: tuple[float, float] | None) -> str:
        hb = self.gs.bus.latest("vehicle/heartbeat")
        mode = f"{hb.mode} {'ARMED' if hb.armed else 'disarmed'}" if hb else "no autopilot"
        a = (f"alpha {math.degrees(alpha[0]):+.1f} / {math.degrees(alpha[1]):+.1f} deg"
             if alpha else "alpha -")
        kind = "rigid" if sigma >= 0.9 else "flexible" if sigma <= 0.1 else "transition"
        return f"{mode} · σ {sigma:.2f} {kind} · {a}"

    async def run(self) -> None:
        """The supervised update loop at `rate_hz`.

        Kept off the main loop's critical path (issue 11): a tick with nothing new to show
        costs a few identity checks; otherwise the frame is computed in one
        loop slice and pushed to viser in the next, so no single callback holds the loop for the
        whole update."""
        period = 1.0 / max(1.0, min(self.cfg.rate_hz, 120.0))
        loop = asyncio.get_running_loop()
        next_t = loop.time()
        while True:
            if self.due():
                t0 = time.perf_counter()
                frame = self.compute()
                t1 = time.perf_counter()
                await asyncio.sleep(0)  # let the loop breathe between the two halves
                t2 = time.perf_counter()
                self.push(frame)
                self.update_ms = (t1 - t0 + time.perf_counter() - t2) * 1e3
            else:
                self.skipped += 1
            self.updates += 1
            next_t += period
            delay = next_t - loop.time()
            if delay < -period:
                next_t = loop.time()
                delay = 0.0
            await asyncio.sleep(max(0.0, delay))

    async def stop(self) -> None:
        # viser's stop joins its thread (up to seconds): keep our loop free meanwhile.
        await asyncio.to_thread(self.server.stop)
