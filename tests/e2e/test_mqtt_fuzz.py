"""MQTT payload fuzz (issue 14): random and mutated payloads on `vsl/+/state`, `vsl/+/status`,
`mocap/+/+/pose` into a real `groundstation run`, and on `vsl/+/cmd` into a real
`groundstation vsl-node` with the simulated Arduino. No crash, no bad value on the bus (the
station's API and its `gs/{vehicle}/...` mirror), and the good messages after the fuzz still
work."""

from __future__ import annotations

import json
import math
import random
import sys
import time
from pathlib import Path
from typing import Any

import pytest

from groundstation.sim.vsl_hardware import VslHardware
from tests.e2e.harness import GsProcess, MqttWatch, Ports, Process, all_finite, wait_until
from tests.support.waiting import wait_for

pytestmark = pytest.mark.slow

N_PER_TOPIC = 500

VSL_STATE = {"t": 0.0, "sigma_target": 0.5, "sigma": 0.4, "encoder": 100, "motor_target": 120, "load_n": 3.0,
             "moving": True, "fault": None, "last_cmd_id": "x", "serial": True}
POSE = {"t": 0.0, "p": [0.1, 0.2, 2.0], "q": [1.0, 0.0, 0.0, 0.0]}
ODD_VALUES: list[Any] = [None, "x", "", True, False, -1, 2, 1e308, -1e308, 0, [], {}, [1, 2], "NaN",
                         "x" * 5000, {"a": 1}, [math.nan], 1.5]


def fuzz_payloads(rng: random.Random, base: dict[str, Any], n: int) -> list[bytes]:
    special = [b"", b"\xff\xfe\x00", b"[" * 100_000, b"{" * 50_000, b"NaN", b"Infinity", b"null",
               b"[]", b'"online"x', json.dumps(base).encode()[:-3], b"x" * 300_000]
    out: list[bytes] = []
    keys = list(base)
    while len(out) < n - len(special):
        k = rng.random()
        if k < 0.15:
            out.append(rng.randbytes(rng.randrange(0, 200)))
            continue
        d = json.loads(json.dumps(base))
        d["t"] = time.time()
        for _ in range(rng.randrange(1, 4)):
            key = rng.choice(keys)
            r = rng.random()
            if r < 0.15:
                d.pop(key, None)
            elif r < 0.3 and isinstance(d.get(key), list):
                d[key] = [rng.choice([math.nan, math.inf, -math.inf, 1e300, "a", None])
                          if rng.random() < 0.5 else v for v in d[key]] + ([0.0] if rng.random() < 0.3 else [])
            elif r < 0.45:
                d[key] = rng.choice([math.nan, math.inf, -math.inf])
            else:
                d[key] = rng.choice(ODD_VALUES)
        out.append(json.dumps(d).encode())  # NaN/Infinity as the literals json allows
    return out + special


def publish_all(watch: MqttWatch, topic: str, payloads: list[bytes]) -> None:
    # QoS 1: the broker acknowledges each, so none is lost on the way in (the fuzz is about the
    # payloads, not about QoS 0 loss under a burst)
    infos = [watch.c.publish(topic, pl, qos=1) for pl in payloads]
    for info in infos:
        info.wait_for_publish(60)


def strict_json(raw: bytes) -> Any:
    def bad(x: str) -> Any:
        raise ValueError(f"non-finite {x} on the bus")
    return json.loads(raw, parse_constant=bad)


def test_fuzzed_vsl_and_mocap_payloads_into_the_ground_station(tmp_path: Path) -> None:
    p = Ports()
    v = "fz"
    gs = GsProcess(p, tmp_path, vehicle=v).start()
    watch = MqttWatch("127.0.0.1", p.mqtt, [f"gs/{v}/#"])
    rng = random.Random(1414)
    try:
        wait_until(lambda: watch.connects > 0 and gs.state()["links"]["mqtt"]["up"], 30, "MQTT up")
        for topic, base in ((f"vsl/{v}/state", VSL_STATE), (f"mocap/{v}/uav/pose", POSE),
                            (f"mocap/{v}/tip/pose", POSE), (f"mocap/{v}/elbow/pose", POSE)):
            publish_all(watch, topic, fuzz_payloads(rng, base, N_PER_TOPIC))
        status = [b"online", b"offline", b"ONLINE", b'"online"', b"", b"\xff", b"online\x00", b"x" * 10_000]
        publish_all(watch, f"vsl/{v}/status", [rng.choice(status) for _ in range(500)] + [b"offline"])
        assert gs.alive()
        s = gs.state()
        assert all_finite(s)
        vsl = s["vsl"]
        for k in ("sigma", "sigma_target"):
            assert vsl[k] is None or 0.0 <= vsl[k] <= 1.0, vsl
        pos = s["vehicle"]["position"]
        assert pos is None or all(math.isfinite(x) and abs(x) < 1e6 for x in pos), pos
        tip = vsl["tip"]
        assert tip["alpha"] is None or all(math.isfinite(a) for a in tip["alpha"]), tip
        # the station works through its backlog at its own pace: wait for the counts, not a time
        seen: list[int] = []

        def settled() -> bool:  # the count has stopped growing: the backlog is worked through
            lk = gs.state()["links"]
            seen.append(lk["vsl"]["rejected"] + lk["mocap"]["rejected"])
            return len(seen) > 3 and seen[-1] == seen[-4] and seen[-1] > 0

        wait_until(settled, 90, "the rejections counted", period_s=0.5)
        assert seen[-1] > 100, seen
        s = gs.state()
        assert all_finite(s)
        # nothing odd in the mirror either
        for _t, _topic, raw, _r in list(watch.msgs):
            if raw:
                strict_json(raw) if raw[:1] in (b"{", b"[") else raw.decode()
        # and the good messages still get through
        good = dict(VSL_STATE, t=time.time(), sigma=0.25, sigma_target=0.3, last_cmd_id="after-fuzz")
        watch.c.publish(f"vsl/{v}/status", b"online", qos=1, retain=False).wait_for_publish(10)
        watch.c.publish(f"vsl/{v}/state", json.dumps(good).encode(), qos=1).wait_for_publish(10)
        wait_until(lambda: (st := gs.get("/api/vsl")[1]["state"]) and st["last_cmd_id"] == "after-fuzz", 30,
                   "a good state after the fuzz")
        # a good UAV and tip pose after the fuzz (stamped now: the station refuses future
        # stamps) become the vehicle's position, each body's position and the link's angle
        uav_p, tip_p = [0.4, -0.3, 2.0], [0.4, -0.3, 1.0]  # the link hanging straight down
        before = gs.state()["mocap"]["bodies"]

        def poses_taken() -> dict[str, Any] | None:
            t = time.time()
            for body, pos in (("uav", uav_p), ("tip", tip_p)):
                pose = dict(POSE, t=t, p=pos)
                watch.c.publish(f"mocap/{v}/{body}/pose", json.dumps(pose).encode(), qos=1).wait_for_publish(10)
            st = gs.state()
            bodies = st["mocap"]["bodies"]
            ok = (all(bodies[b]["rx"] > before[b]["rx"] for b in ("uav", "tip"))
                  and bodies["uav"]["position"] == uav_p and bodies["tip"]["position"] == tip_p
                  and st["vehicle"]["position"] == uav_p and st["vehicle"]["position_source"] == "mocap"
                  and st["vsl"]["tip"]["alpha"] is not None and st["vsl"]["tip"]["position"] == tip_p)
            return st if ok else None

        st = wait_for(poses_taken, 30, "good poses taken after the fuzz", period_s=0.1)
        assert all(abs(a) < 1e-6 for a in st["vsl"]["tip"]["alpha"]), st["vsl"]["tip"]
        print(f"\nRELIABILITY MQTT fuzz into the GS: {4 * N_PER_TOPIC + 500} payloads, "
              f"vsl rejected {s['links']['vsl']['rejected']}, mocap rejected {s['links']['mocap']['rejected']}, "
              f"MQTT (re)connects of the station {gs.output().count('MQTT connected')}")
    finally:
        watch.close()
        gs.stop()


def test_fuzzed_commands_into_the_vsl_node(tmp_path: Path) -> None:
    hw = VslHardware()
    port = hw.serve_tcp()
    hw.start_clock()
    p = Ports()
    v = "fzn"
    gs = GsProcess(p, tmp_path, vehicle=v).start()  # its embedded broker
    node = Process([sys.executable, "-m", "groundstation", "vsl-node", "--serial", f"socket://127.0.0.1:{port}",
                    "--mqtt", f"mqtt://127.0.0.1:{p.mqtt}", "--vehicle", v], tmp_path / "node.log").start()
    watch = MqttWatch("127.0.0.1", p.mqtt, [f"vsl/{v}/state"])
    rng = random.Random(77)
    try:
        wait_until(lambda: gs.state()["links"]["vsl"]["up"], 60, "the node up")
        cmds = fuzz_payloads(rng, {"sigma": 0.5, "id": "a"}, N_PER_TOPIC // 2) + \
            fuzz_payloads(rng, {"mode": "rigid", "id": "b"}, N_PER_TOPIC // 2)
        t0 = time.monotonic()
        publish_all(watch, f"vsl/{v}/cmd", cmds)
        wait_until(lambda: len(watch.since(t0, f"vsl/{v}/state")) > 20, 30, "states during the fuzz")
        assert node.alive()
        states = [strict_json(raw) for raw in watch.since(t0, f"vsl/{v}/state")]
        for st in states:
            assert 0.0 <= st["sigma_target"] <= 1.0 and 0.0 <= st["sigma"] <= 1.0, st
        assert hw.p.limit_min_counts <= hw.target <= hw.p.limit_max_counts
        # a good command after the fuzz is applied
        watch.c.publish(f"vsl/{v}/cmd", json.dumps({"sigma": 0.2, "id": "good"}).encode(), qos=1).wait_for_publish(10)
        wait_until(lambda: any(strict_json(r).get("last_cmd_id") == "good" and strict_json(r)["fault"] is None
                               for r in watch.since(t0, f"vsl/{v}/state")[-5:]), 30, "the good command applied")
        print(f"\nRELIABILITY MQTT fuzz into the VSL node: {len(cmds)} commands, node alive, target within limits")
    finally:
        watch.close()
        node.stop()
        gs.stop()
        hw.close()
