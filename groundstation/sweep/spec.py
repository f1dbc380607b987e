"""The sweep's spec (a TOML file): the scenario, the axes, and the runs they expand to.

    scenario = "pickplace"          # pickplace | hover_impacts | fans
    batch = 5000                    # runs stepped together (optional, default 5000)

    [axes]
    policy = ["flexible", "rigid", "combined", "scheduler"]
    payload_kg = [0.5, 1.0, 2.0]
    gust_scale = {start = 0.5, stop = 2.0, num = 3}   # a range: num values, both ends included
    blow_scale = 1.0                                   # one value
    transition_s = 7.8
    seed = {start = 0, stop = 100}                     # a range: stop excluded, step 1

    [axes.scheduler]                # `[scheduler]` settings, varied for the scheduler's runs only
    attitude_on_rad = [0.06, 0.10, 0.14]
    swing_on_j_per_kg = {start = 0.1, stop = 0.4, step = 0.1}

Every axis is a value, a list, or a range: `{start, stop}` with `step` (default 1; stop
excluded, as Python's range) or `num` (that many values from start to stop, both included).
Runs are the product of the axes, `seed` varying fastest; the scheduler's axes multiply only
the runs of policy "scheduler" (the other policies ignore them). A run's index is its place in
that order: the part files, the resume and the Dask batches are keyed by it.
"""

from __future__ import annotations

import difflib
import hashlib
import itertools
import json
import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from groundstation.devices.tables import TableError
from groundstation.sweep.scenarios import POLICIES, SCENARIOS, SCHEDULER_AXES, RunParams

DEFAULT_BATCH = 5000
# axis -> (default, kind, check, what it is)
AXES: dict[str, tuple[Any, str, str]] = {
    "policy": ("scheduler", "policy", "flexible, rigid, combined or scheduler"),
    "payload_kg": (2.0, "float", "the box (pick-and-place) or the payload at the tip (hovers), kg, 0-20"),
    "gust_scale": (1.0, "float", "times the seed's gust (0.5-1.2 N at 1), >= 0"),
    "blow_scale": (1.0, "float", "times the seed's blow at the tip, >= 0"),
    "transition_s": (7.8, "float", "the VSL's full transition time, s, > 0"),
    "seed": (0, "int", "draws the gust, the nudges, the contacts and the blows, integers >= 0"),
}
TOP_KEYS = ("scenario", "batch", "axes", "title")


class SpecError(ValueError):
    """A bad spec: the message names the key."""


def _did_you_mean(key: str, choices: list[str]) -> str:
    close = difflib.get_close_matches(key, choices, n=1)
    return f" (did you mean {close[0]!r}?)" if close else f" (known: {', '.join(choices)})"


def expand(key: str, value: Any) -> list[Any]:
    """An axis's values from a value, a list or a range table; SpecError naming `key` otherwise."""
    if isinstance(value, dict):
        unknown = set(value) - {"start", "stop", "step", "num"}
        if unknown:
            raise SpecError(f"{key}: unknown range key {sorted(unknown)[0]!r} (a range is "
                            "{start, stop, step} or {start, stop, num})")
        if "start" not in value or "stop" not in value:
            raise SpecError(f"{key}: a range needs start and stop, got {value!r}")
        if "step" in value and "num" in value:
            raise SpecError(f"{key}: a range has step or num, not both")
        start, stop = value["start"], value["stop"]
        for k_, v in (("start", start), ("stop", stop)):
            if not _num(v):
                raise SpecError(f"{key}.{k_}: must be a number, got {v!r}")
        if "num" in value:
            num = value["num"]
            if not isinstance(num, int) or isinstance(num, bool) or num < 1:
                raise SpecError(f"{key}.num: must be an integer >= 1, got {num!r}")
            if num == 1:
                return [start]
            out = [start + (stop - start) * i / (num - 1) for i in range(num)]
            return [round(v, 12) for v in out]
        step = value.get("step", 1)
        if not _num(step) or step <= 0:
            raise SpecError(f"{key}.step: must be a number > 0, got {step!r}")
        if stop <= start:
            raise SpecError(f"{key}: empty range: stop ({stop!r}) must be above start ({start!r})")
        count = math.ceil((stop - start) / step - 1e-9)
        if count > 10_000_000:
            raise SpecError(f"{key}: {count} values: too many")
        if all(isinstance(v, int) for v in (start, stop, step)):
            return list(range(start, stop, step))
        return [round(start + i * step, 12) for i in range(count)]
    if isinstance(value, list):
        if not value:
            raise SpecError(f"{key}: an empty list gives no runs")
        return list(value)
    return [value]


def _num(v: Any) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v)


def _check(key: str, kind: str, values: list[Any]) -> list[Any]:
    out = []
    for v in values:
        if kind == "policy":
            if v not in POLICIES:
                raise SpecError(f"axes.policy: unknown policy {v!r}{_did_you_mean(str(v), list(POLICIES))}")
            out.append(v)
        elif kind == "int":
            if not isinstance(v, int) or isinstance(v, bool) or v < 0:
                raise SpecError(f"axes.{key}: must be integers >= 0, got {v!r}")
            out.append(v)
        else:
            if not _num(v):
                raise SpecError(f"axes.{key}: must be finite numbers, got {v!r}")
            v = float(v)
            bad = ((key == "payload_kg" and not 0.0 <= v <= 20.0) or (key == "transition_s" and v <= 0.0)
                   or (key in ("gust_scale", "blow_scale") and v < 0.0))
            if bad:
                raise SpecError(f"axes.{key}: {v!r} is out of range ({AXES[key][2]})")
            out.append(v)
    if len(set(out)) != len(out):
        raise SpecError(f"axes.{key}: a value is listed twice (runs would repeat)")
    return out


@dataclass
class Spec:
    """A parsed spec: the scenario, each axis's values, the batch size."""

    scenario: str = "pickplace"
    axes: dict[str, list[Any]] = field(default_factory=dict)
    scheduler_axes: dict[str, list[float]] = field(default_factory=dict)
    batch: int = DEFAULT_BATCH
    title: str = ""

    def runs(self) -> list[RunParams]:
        """Every run, in index order."""
        out: list[RunParams] = []
        names = list(AXES)
        sched_names = list(self.scheduler_axes)
        sched_grid = list(itertools.product(*self.scheduler_axes.values())) or [()]
        for policy in self.axes["policy"]:
            grid = sched_grid if policy == "scheduler" else [()]
            for sv in grid:
                sched = tuple(zip(sched_names, sv, strict=False)) if policy == "scheduler" else ()
                for vals in itertools.product(*(self.axes[k] for k in names[1:])):
                    kw = dict(zip(names[1:], vals, strict=True))
                    out.append(RunParams(scenario=self.scenario, policy=policy, scheduler=sched, **kw))
        return out

    def digest(self) -> str:
        """What identifies the sweep's runs (a resumed sweep must be the same one)."""
        d = {"scenario": self.scenario, "axes": self.axes, "scheduler": self.scheduler_axes, "batch": self.batch}
        return hashlib.sha256(json.dumps(d, sort_keys=True).encode()).hexdigest()[:16]

    def cell_axes(self) -> list[str]:
        """The axes that make a cell (everything but the seed), as row columns."""
        return ["policy"] + [f"scheduler.{k}" for k in self.scheduler_axes] + [
            k for k in AXES if k not in ("policy", "seed")]


def parse(data: dict[str, Any]) -> Spec:
    """A spec from its TOML table; SpecError naming the key that is wrong."""
    if not isinstance(data, dict):
        raise SpecError("a spec is a TOML table")
    for k in data:
        if k not in TOP_KEYS:
            raise SpecError(f"unknown key {k!r}{_did_you_mean(k, list(TOP_KEYS))}")
    scenario = data.get("scenario", "pickplace")
    if scenario not in SCENARIOS:
        raise SpecError(f"scenario: unknown scenario {scenario!r}{_did_you_mean(str(scenario), list(SCENARIOS))}")
    batch = data.get("batch", DEFAULT_BATCH)
    if not isinstance(batch, int) or isinstance(batch, bool) or not 1 <= batch <= 100_000:
        raise SpecError(f"batch: must be an integer in 1..100000, got {batch!r}")
    raw = data.get("axes", {})
    if not isinstance(raw, dict):
        raise SpecError("axes: must be a table")
    axes: dict[str, list[Any]] = {}
    sched: dict[str, list[float]] = {}
    for k, v in raw.items():
        if k == "scheduler":
            if not isinstance(v, dict):
                raise SpecError("axes.scheduler: must be a table of [scheduler] settings")
            for sk, sv in v.items():
                if sk not in SCHEDULER_AXES:
                    raise SpecError(f"axes.scheduler.{sk}: not a setting a sweep varies"
                                    f"{_did_you_mean(sk, list(SCHEDULER_AXES))}")
                vals = expand(f"axes.scheduler.{sk}", sv)
                for x in vals:
                    if not _num(x) or x < 0:
                        raise SpecError(f"axes.scheduler.{sk}: must be numbers >= 0, got {x!r}")
                sched[sk] = [float(x) for x in vals]
            continue
        if k not in AXES:
            raise SpecError(f"axes.{k}: unknown axis{_did_you_mean(k, list(AXES) + ['scheduler'])}")
        axes[k] = _check(k, AXES[k][1], expand(f"axes.{k}", v))
    for k, (default, _, _) in AXES.items():
        axes.setdefault(k, [default])
    spec = Spec(scenario=scenario, axes=axes, scheduler_axes=sched, batch=batch, title=str(data.get("title", "")))
    if "scheduler" in axes["policy"]:
        for combo in itertools.product(*sched.values()):
            p = RunParams(scheduler=tuple(zip(sched, combo, strict=True)))
            try:
                p.settings()
            except (TableError, ValueError) as exc:
                raise SpecError(f"axes.scheduler: {dict(p.scheduler)} is not a valid [scheduler]: {exc}") from None
    return spec


def load(path: str | Path) -> Spec:
    """A spec from a TOML file; SpecError (with the file's name) when it is wrong."""
    p = Path(path)
    try:
        data = tomllib.loads(p.read_text())
    except OSError as exc:
        raise SpecError(f"{p}: cannot read: {exc.strerror}") from None
    except tomllib.TOMLDecodeError as exc:
        raise SpecError(f"{p}: not valid TOML: {exc}") from None
    try:
        return parse(data)
    except SpecError as exc:
        raise SpecError(f"{p}: {exc}") from None
