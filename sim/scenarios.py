"""Headless simulations: no sockets, no asyncio, as fast as the CPU allows.

`groundstation sim --headless --scenario paper --sigma S --duration T --trace FILE.csv` runs the
paper's one-axis model (docs/interfaces.md, "Model trace"); `impacts`, `fans` and `pickup` run the
full two-axis model (sim.dynamics.FullModel) through the paper's experiments. The CLI owner wires
`add_headless_arguments(parser)` and `run_headless(args)` into `groundstation sim`.

Every trace is a CSV whose first line is `# params: {JSON}` (the paper's nine parameters
J, Dc, Kc, m_p, l, c_p, k_max, c_max, g, plus a "scenario" object describing the run), then a
header row, then one row per sample. Scenarios are also plain generators (`paper_rows`,
`impacts_rows`, `fans_rows`, `pickup_rows`) for use from Python.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import sys
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import Any, TextIO

from groundstation.sim.dynamics import FullModel, PaperModel
from groundstation.sim.params import SimParams

PAPER_COLUMNS = ("t", "sigma", "theta", "theta_dot", "alpha", "alpha_dot", "tau_w", "tau_d")
FULL_COLUMNS = ("t", "sigma", "x", "y", "z", "roll", "pitch", "yaw", "tip_x", "tip_y", "tip_z",
                "alpha_x", "alpha_y", "alpha_x_dot", "alpha_y_dot", "thrust_n", "tension_n",
                "battery", "impulse_n_s", "fan_n", "payload_kg", "sp_x", "sp_y", "sp_z")
SCENARIOS = ("paper", "impacts", "fans", "pickup")
DEFAULT_DURATION_S = {"paper": 10.0, "impacts": 40.0, "fans": 40.0, "pickup": 64.0}
# plate, plate, empty box, bare tip (the VSL-standalone pick-and-place)
# the full model's controller runs at 100 Hz and its sub-steps are exact: 10 ms steps are as
# good as 2.5 ms ones to 2e-4 (tests/sim/test_dynamics.py) and 4x cheaper
DEFAULT_DT_S = {"paper": 0.0025, "impacts": 0.01, "fans": 0.01, "pickup": 0.01}
DEFAULT_PAYLOAD_KG = {"paper": 2.0, "impacts": 2.0, "fans": 0.2, "pickup": 0.0}
# The paper's VSL-standalone pick-and-place: (time s, action, argument). Approach flexible,
# stiffen, lower the tip into the box, lift it, relax for transport, stiffen, lower, release.
PICKUP_PLAN: tuple[tuple[float, str, Any], ...] = (
    (2.0, "goto", (2.0, 0.0, 2.0)),
    (8.0, "sigma", 1.0),
    (16.0, "goto", (2.0, 0.0, 1.3)),
    (20.0, "attach", None),
    (21.0, "goto", (2.0, 0.0, 2.0)),
    (24.0, "sigma", 0.0),
    (32.0, "goto", (-2.0, 0.0, 2.0)),
    (38.0, "sigma", 1.0),
    (46.0, "goto", (-2.0, 0.0, 1.3)),
    (50.0, "release", None),
    (51.0, "goto", (-2.0, 0.0, 2.0)),
    (54.0, "sigma", 0.0),
)
PROGRESS_EVERY_S = 2.0  # wall time between progress lines on long runs


class ScenarioError(ValueError):
    """A bad scenario argument; the message names the flag."""


@dataclass(frozen=True)
class Scenario:
    """One headless run, validated.

    Args:
        name: "paper", "impacts" or "fans".
        sigma: constant stiffness in [0, 1]; None = flexible for the first half, then the
            7.8 s transition to rigid (impacts, fans). The paper scenario defaults to 0.
        duration_s: simulated time, s.
        dt: integration step, s (0.0025 = the autopilot's 400 Hz).
        payload_kg: mass at the tip.
        seed: gust phases (fans).
        impulse_n_s: tip impact strength (impacts), along +x (east).
        impact_every_s: time between impacts.
        tau_d: paper: amplitude of the disturbance torque pulse at the tip, N m.
        pulse_s: paper: pulse length, s (starts at t = 1 s).
        fan_n: fans: steady force on the tip along +x, N.
        box_kg: pickup: mass of the parcel picked up (the paper's box with a 2 kg plate).
        gust_n, gust_hz: fans: gust amplitude (N) and main frequency (Hz).
        trace_hz: trace sample rate; None = every step (paper) or 100 Hz (full model).
    """

    name: str = "paper"
    sigma: float | None = None
    duration_s: float = 10.0
    dt: float = 0.0025
    payload_kg: float = 2.0
    seed: int = 0
    impulse_n_s: float = 1.0
    impact_every_s: float = 4.0
    tau_d: float = 2.0
    pulse_s: float = 0.2
    fan_n: float = 1.0
    box_kg: float = 2.0
    gust_n: float = 0.5
    gust_hz: float = 0.5
    trace_hz: float | None = None

    def validate(self) -> None:
        """Raise ScenarioError with a message naming the flag at fault."""
        def finite(flag: str, v: float) -> None:
            if not isinstance(v, int | float) or not math.isfinite(v):
                raise ScenarioError(f"{flag} must be a finite number, got {v!r}")

        if self.name not in SCENARIOS:
            raise ScenarioError(f"--scenario must be one of {', '.join(SCENARIOS)}, got {self.name!r}")
        if self.sigma is not None:
            finite("--sigma", self.sigma)
            if not 0.0 <= self.sigma <= 1.0:
                raise ScenarioError(f"--sigma must be in [0, 1] (0 flexible, 1 rigid), got {self.sigma}")
        finite("--duration", self.duration_s)
        if not 0.0 < self.duration_s <= 1e6:
            raise ScenarioError(f"--duration must be > 0 s (and at most 1e6), got {self.duration_s}")
        finite("--dt", self.dt)
        if not 0.0 < self.dt <= 0.01:
            raise ScenarioError(f"--dt must be in (0, 0.01] s, got {self.dt}")
        finite("--payload-kg", self.payload_kg)
        if not 0.0 <= self.payload_kg <= 20.0:
            raise ScenarioError(f"--payload-kg must be in [0, 20], got {self.payload_kg}")
        for flag, v in (("--impulse", self.impulse_n_s), ("--tau-d", self.tau_d), ("--fan-n", self.fan_n)):
            finite(flag, v)
            if abs(v) > 1000.0:
                raise ScenarioError(f"{flag} beyond +-1000, got {v}")
        for flag, v in (("--impact-every", self.impact_every_s), ("--pulse-s", self.pulse_s),
                        ("--gust-hz", self.gust_hz)):
            finite(flag, v)
            if v <= 0.0:
                raise ScenarioError(f"{flag} must be > 0, got {v}")
        finite("--box-kg", self.box_kg)
        if not 0.0 <= self.box_kg <= 10.0:
            raise ScenarioError(f"--box-kg must be in [0, 10], got {self.box_kg}")
        finite("--gust-n", self.gust_n)
        if self.gust_n < 0.0:
            raise ScenarioError(f"--gust-n must be >= 0, got {self.gust_n}")
        if self.trace_hz is not None:
            finite("--trace-hz", self.trace_hz)
            if self.trace_hz <= 0.0:
                raise ScenarioError(f"--trace-hz must be > 0, got {self.trace_hz}")

    @property
    def steps(self) -> int:
        return max(1, int(round(self.duration_s / self.dt)))

    def decimation(self) -> int:
        """Steps between trace rows."""
        hz = self.trace_hz if self.trace_hz is not None else (None if self.name == "paper" else 100.0)
        if hz is None:
            return 1
        return max(1, int(round(1.0 / (hz * self.dt))))


# ------------------------------------------------------------------ the paper's model


def paper_disturbance(sc: Scenario, t: float) -> float:
    """tau_d(t): a rectangular torque pulse at the tip from t = 1 s for `pulse_s`."""
    return sc.tau_d if 1.0 <= t + 1e-12 < 1.0 + sc.pulse_s - 1e-12 else 0.0


def paper_rows(sc: Scenario, params: SimParams | None = None) -> Iterator[tuple[float, ...]]:
    """Rows of PAPER_COLUMNS: the first at t = 0 (at rest), then one per `decimation()` steps.

    The torques are held over each step (zero-order hold), so a pulse whose edges fall on
    the step grid is integrated exactly.
    """
    sigma = 0.0 if sc.sigma is None else sc.sigma
    model = PaperModel((params or SimParams()).paper(sc.payload_kg), sigma=sigma)
    every = sc.decimation()
    yield (0.0, sigma, 0.0, 0.0, 0.0, 0.0, 0.0, paper_disturbance(sc, 0.0))
    dt = sc.dt
    for k in range(sc.steps):
        tau_d = paper_disturbance(sc, k * dt)
        model.step(dt, 0.0, tau_d)
        if (k + 1) % every == 0:
            t = (k + 1) * dt
            yield (t, sigma, model.theta, model.theta_dot, model.alpha, model.alpha_dot, 0.0,
                   paper_disturbance(sc, t))


# ------------------------------------------------------------------ the full model


def sigma_schedule(sc: Scenario, params: SimParams) -> Callable[[float], float]:
    """sigma(t): constant, or flexible until half time then the paper's 7.8 s ramp to rigid."""
    if sc.sigma is not None:
        s = sc.sigma
        return lambda t: s
    t0 = 0.5 * sc.duration_s
    rate = 1.0 / params.vsl.transition_s

    def sched(t: float) -> float:
        return min(max((t - t0) * rate, 0.0), 1.0)
    return sched


def impact_times(sc: Scenario, params: SimParams) -> list[float]:
    """When the tip is hit: every `impact_every_s` from 1 s, never while sigma is moving."""
    sched = sigma_schedule(sc, params)
    times, t = [], 1.0
    while t < sc.duration_s - 0.5:
        s = sched(t)
        if s in (0.0, 1.0) or sc.sigma is not None:
            times.append(round(t, 9))
        t += sc.impact_every_s
    return times


def _full_row(m: FullModel, impulse: float, fan: float) -> tuple[float, ...]:
    pos, att, tip = m.position, m.attitude, m.tip_position()
    al, ald = m.alpha, m.alpha_dot
    sp = m.position_setpoint
    return (m.t, m.sigma, pos[0], pos[1], pos[2], att[0], att[1], att[2], tip[0], tip[1], tip[2],
            al[0], al[1], ald[0], ald[1], m.thrust_n, m.link_tension_n(), m.battery_fraction(),
            impulse, fan, m.payload_kg, sp[0], sp[1], sp[2])


def _full_rows(sc: Scenario, params: SimParams | None, fans: bool) -> Iterator[tuple[float, ...]]:
    p = params or SimParams()
    m = FullModel(p, payload_kg=sc.payload_kg, start="air")
    sched = sigma_schedule(sc, p)
    hits = [] if fans else impact_times(sc, p)
    hit_steps = {int(round(t / sc.dt)): t for t in hits}
    fan_step = int(round(1.0 / sc.dt)) if fans else -1
    every = sc.decimation()
    m.sigma = sched(0.0)
    yield _full_row(m, 0.0, 0.0)
    impulse_acc = 0.0
    fan_now = 0.0
    for k in range(sc.steps):
        if k == fan_step:
            m.set_fan((sc.fan_n, 0.0, 0.0), sc.gust_n, sc.gust_hz, sc.seed)
            fan_now = sc.fan_n
        if k in hit_steps:
            m.apply_tip_impulse((sc.impulse_n_s, 0.0, 0.0))
            impulse_acc += sc.impulse_n_s
        m.sigma = sched(k * sc.dt)
        m.step(sc.dt)
        if (k + 1) % every == 0:
            fan = float(m.tip_force()[0]) if fan_now else 0.0
            yield _full_row(m, impulse_acc, fan)
            impulse_acc = 0.0


def impacts_rows(sc: Scenario, params: SimParams | None = None) -> Iterator[tuple[float, ...]]:
    """Rows of FULL_COLUMNS for the impacts experiment (2 kg plate, hits at the tip).

    `impulse_n_s` is the impulse applied since the previous row.
    """
    return _full_rows(sc, params, fans=False)


def fans_rows(sc: Scenario, params: SimParams | None = None) -> Iterator[tuple[float, ...]]:
    """Rows of FULL_COLUMNS for the fans experiment (empty box, steady + gusty force from 1 s)."""
    return _full_rows(sc, params, fans=True)


def pickup_rows(sc: Scenario, params: SimParams | None = None) -> Iterator[tuple[float, ...]]:
    """Rows of FULL_COLUMNS for the pick-and-place of PICKUP_PLAN (box of `box_kg`).

    sigma follows the plan's targets at the paper's transition rate (1 / 7.8 s), or stays at
    `sc.sigma` when given (the paper's flexible-only trial: `--sigma 0`).
    """
    p = params or SimParams()
    m = FullModel(p, payload_kg=sc.payload_kg, start="air")
    events: dict[int, list[tuple[str, Any]]] = {}
    for t, action, arg in PICKUP_PLAN:
        events.setdefault(int(round(t / sc.dt)), []).append((action, arg))
    rate = sc.dt / p.vsl.transition_s
    target = sigma = 0.0 if sc.sigma is None else sc.sigma
    m.sigma = sigma
    every = sc.decimation()
    yield _full_row(m, 0.0, 0.0)
    for k in range(sc.steps):
        for action, arg in events.get(k, ()):
            if action == "goto":
                m.position_setpoint = arg
            elif action == "sigma" and sc.sigma is None:
                target = float(arg)
            elif action == "attach":
                m.payload_kg = sc.payload_kg + sc.box_kg
            elif action == "release":
                m.payload_kg = sc.payload_kg
        sigma += min(max(target - sigma, -rate), rate)
        m.sigma = sigma
        m.step(sc.dt)
        if (k + 1) % every == 0:
            yield _full_row(m, 0.0, 0.0)


def trace_header(sc: Scenario, params: SimParams | None = None) -> dict[str, Any]:
    """The `# params:` JSON: the nine paper parameters plus a "scenario" object."""
    p = params or SimParams()
    head: dict[str, Any] = dict(p.paper(sc.payload_kg).as_dict())
    info = dataclasses.asdict(sc)
    info["sigma_schedule"] = "constant" if sc.sigma is not None else "flexible, then ramp to rigid at half time"
    if sc.name == "paper":
        info["disturbance"] = f"tau_d pulse {sc.tau_d} N m at the tip from t=1 s for {sc.pulse_s} s"
    else:
        info["model"] = "FullModel"
        if sc.name == "pickup":
            info["plan"] = [list(e) for e in PICKUP_PLAN]
        if sc.name == "impacts":
            info["impact_times_s"] = impact_times(sc, p)
    head["scenario"] = info
    return head


def write_trace(sc: Scenario, out: TextIO, params: SimParams | None = None,
                progress: Callable[[float], None] | None = None) -> int:
    """Run the scenario and write its CSV trace to `out`; return the number of data rows.

    Args:
        sc: the validated scenario.
        out: a text stream.
        params: simulator constants (default `SimParams()`).
        progress: called with the simulated time now and then (on long runs).
    """
    sc.validate()
    rows_fn = {"paper": paper_rows, "impacts": impacts_rows, "fans": fans_rows,
               "pickup": pickup_rows}[sc.name]
    columns = PAPER_COLUMNS if sc.name == "paper" else FULL_COLUMNS
    out.write("# params: " + json.dumps(trace_header(sc, params), separators=(",", ":")) + "\n")
    out.write(",".join(columns) + "\n")
    n = 0
    fmt = ",".join(["%.10g"] * len(columns)) + "\n"
    last = time.monotonic()
    for row in rows_fn(sc, params):
        out.write(fmt % row)
        n += 1
        if progress is not None and n % 256 == 0:
            now = time.monotonic()
            if now - last >= PROGRESS_EVERY_S:
                last = now
                progress(row[0])
    return n


# ------------------------------------------------------------------ CLI


def add_headless_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the headless flags to `groundstation sim` (flags the parser already has are kept).

    Args:
        parser: the `sim` sub-command's parser.
    """
    have = set(parser._option_string_actions)  # noqa: SLF001  (argparse has no public query)

    def add(flag: str, **kw: Any) -> None:
        if flag not in have:
            parser.add_argument(flag, **kw)

    g = parser.add_argument_group("headless simulation (--headless)")

    def addg(flag: str, **kw: Any) -> None:
        if flag not in have:
            g.add_argument(flag, **kw)

    add("--headless", action="store_true",
        help="run a scenario without sockets, as fast as possible, and write a CSV trace")
    addg("--scenario", default="paper",
         help=f"headless scenario: {', '.join(SCENARIOS)} (default paper)")
    addg("--sigma", type=float, default=None,
         help="stiffness 0 (flexible) .. 1 (rigid); default: paper 0, others flexible then rigid")
    addg("--duration", type=float, default=None, metavar="S",
         help="simulated seconds (default paper 10, impacts 40, fans 40, pickup 64)")
    addg("--trace", default=None, metavar="FILE.csv", help="write the CSV trace here")
    addg("--dt", type=float, default=None, metavar="S",
         help="integration step (default: paper 0.0025, full-model scenarios 0.01)")
    add("--payload-kg", type=float, default=None,
        help="mass at the VSL tip, kg (live default 2; headless: paper/impacts 2, fans 0.2, pickup 0)")
    addg("--seed", type=int, default=0, help="random seed (fan gusts)")
    addg("--impulse", type=float, default=1.0, metavar="N_S", help="impacts: tip impulse along +x, N s")
    addg("--impact-every", type=float, default=4.0, metavar="S", help="impacts: seconds between hits")
    addg("--tau-d", type=float, default=2.0, metavar="N_M",
         help="paper: disturbance torque pulse at the tip, N m (from t=1 s)")
    addg("--pulse-s", type=float, default=0.2, metavar="S", help="paper: length of the torque pulse")
    addg("--fan-n", type=float, default=1.0, metavar="N", help="fans: steady force on the tip along +x")
    addg("--box-kg", type=float, default=2.0, metavar="KG", help="pickup: mass of the parcel")
    addg("--gust-n", type=float, default=0.5, metavar="N", help="fans: gust amplitude")
    addg("--gust-hz", type=float, default=0.5, metavar="HZ", help="fans: main gust frequency")
    addg("--trace-hz", type=float, default=None, metavar="HZ",
         help="trace sample rate (default: every step for paper, 100 Hz otherwise)")


def scenario_from_args(args: argparse.Namespace) -> Scenario:
    """Build (and validate) a Scenario from parsed flags; ScenarioError on bad values."""
    name = getattr(args, "scenario", None) or "paper"
    duration = getattr(args, "duration", None)
    payload = getattr(args, "payload_kg", None)
    sc = Scenario(
        name=name,
        sigma=getattr(args, "sigma", None),
        duration_s=DEFAULT_DURATION_S.get(name, 10.0) if duration is None else duration,
        dt=DEFAULT_DT_S.get(name, 0.0025) if getattr(args, "dt", None) is None else args.dt,
        payload_kg=DEFAULT_PAYLOAD_KG.get(name, 2.0) if payload is None else payload,
        seed=int(getattr(args, "seed", 0) or 0),
        impulse_n_s=getattr(args, "impulse", 1.0),
        impact_every_s=getattr(args, "impact_every", 4.0),
        tau_d=getattr(args, "tau_d", 2.0),
        pulse_s=getattr(args, "pulse_s", 0.2),
        fan_n=getattr(args, "fan_n", 1.0),
        box_kg=getattr(args, "box_kg", 2.0),
        gust_n=getattr(args, "gust_n", 0.5),
        gust_hz=getattr(args, "gust_hz", 0.5),
        trace_hz=getattr(args, "trace_hz", None),
    )
    sc.validate()
    return sc


class _NullOut:
    def write(self, s: str) -> int:
        return len(s)


def run_headless(args: argparse.Namespace) -> int:
    """Run the scenario the flags describe; print a one-line summary. Returns the exit code.

    0 on success, 2 on a bad flag value, 1 when the trace cannot be written.

    Args:
        args: parsed flags (see `add_headless_arguments`).
    """
    try:
        sc = scenario_from_args(args)
    except ScenarioError as exc:
        print(f"groundstation sim --headless: {exc}", file=sys.stderr)
        return 2
    path = getattr(args, "trace", None)

    def progress(t: float) -> None:
        print(f"  {sc.name}: {t:.1f} / {sc.duration_s:g} s simulated ({100.0 * t / sc.duration_s:.0f}%)",
              file=sys.stderr, flush=True)

    wall0 = time.perf_counter()
    try:
        if path:
            with open(path, "w", encoding="utf-8", newline="") as f:
                rows = write_trace(sc, f, progress=progress)
        else:
            rows = write_trace(sc, _NullOut(), progress=progress)  # type: ignore[arg-type]
    except OSError as exc:
        print(f"groundstation sim --headless: cannot write trace {path!r}: {exc}", file=sys.stderr)
        return 1
    wall = time.perf_counter() - wall0
    sim_t = sc.steps * sc.dt
    rtf = sim_t / wall if wall > 0 else float("inf")
    sigma = f"{sc.sigma or 0.0:g}"
    if sc.sigma is None and sc.name != "paper":
        sigma = "per the pickup plan" if sc.name == "pickup" else "flexible->rigid"
    print(f"{sc.name}: sigma {sigma}, {rows} rows, {sim_t:.3f} s simulated in {wall:.3f} s wall "
          f"({rtf:.0f}x real time) at dt {sc.dt:g} s" + (f" -> {path}" if path else ""))
    return 0


def main(argv: list[str] | None = None) -> int:
    """`python -m groundstation.sim.scenarios --scenario paper ...` (same flags, without `groundstation`)."""
    parser = argparse.ArgumentParser(prog="python -m groundstation.sim.scenarios", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    add_headless_arguments(parser)
    return run_headless(parser.parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
