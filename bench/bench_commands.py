"""E-stop, disable and enable: from the HTTP call to the relay acting, seen at the follower.

Two ways in, both timed: the relay process's own command port (`urls.teleop_commands`, what
the dashboard's buttons and `Client.teleop` use) and the main process's API (`POST /api/estop`).

The product and its load as in bench_teleop_latency.py (run + sim, recorder, two dashboard and
one viser client), the leader at `--rate` (1 kHz) with teleop tracking. Each try:

- `POST /api/estop` (then `/api/teleop/disable`): the time from the request being sent to the
  last new leader sample arriving at the follower (the stream stopping, or holding: a repeated
  reference is not new); a sample sent more than 10 ms after the API answered that still reaches
  the follower is a leak (there must be none);
- `POST /api/teleop/enable` after each: the time to the first reference (aligning) at the follower;
  then the bench waits for tracking again.

Also the HTTP answer time of each call. Goal (issue 11): each command reaches the relay in < 10 ms
at p99 (checked on the command port's path; the API's is printed beside it).

Baseline, measured in the same run, under the same load, interleaved with the product's tries:
the minimal asyncio relay (bench/harness.py `relay`) with a minimal HTTP server of its own
(asyncio streams, no framework): `POST /stop` (the stop commands' baseline) and `POST /start`
(enable's), timed the same way at its own follower. It is the floor of "an HTTP call reaches a
relay" on this machine at this moment; the product's figures are printed as a ratio to it.

    python bench/bench_commands.py --quick     # 5 tries of each
    python bench/bench_commands.py --tries 50
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from collections.abc import Callable
from functools import partial
from typing import Any

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))

from bench.harness import Flight, add_flight_args, check, clock, fmt, http, log, pct, wait_for  # noqa: E402


def stop_latency(res: dict[str, Any], t_req: float, t_resp: float, t_end: float) -> tuple[float, int]:
    """(last new leader sample arriving at the follower - t_req, leaks) for a stop command.

    A new sample is a reference carrying a leader sequence number not seen before (a relay that
    holds by repeating its last reference sends none). NaN when new samples still arrive in the
    window's last 100 ms (the stream never stopped). Leaks: samples sent more than 10 ms after
    the API answered that still reached the follower."""
    sent_t: dict[int, float] = res["sent_t"]
    seen: set[int] = set()
    last = t_req
    leaks = 0
    for t, seq in res["arrivals"]:
        if seq < 1 or seq in seen:
            continue
        seen.add(seq)
        if t >= t_req:
            last = max(last, t)
        if sent_t.get(seq, 0.0) > t_resp + 0.010:
            leaks += 1
    if last > t_end - 0.1:
        return float("nan"), leaks
    return last - t_req, leaks


def first_arrival(res: dict[str, Any], t_req: float) -> float:
    return next((t - t_req for t, _ in res["arrivals"] if t >= t_req), float("nan"))


def _answered(post: Callable[[], tuple[int, Any]], what: str) -> float:
    """Send the command; when it was sent (the bench ends on an answer other than 200)."""
    t_req = clock()
    code, body = post()
    if code != 200:
        raise SystemExit(f"bench: {what}: {code} {body}")
    return t_req


def timed_stop(gen: Any, target: str, post: Callable[[], tuple[int, Any]],
               what: str) -> tuple[float, int, float]:
    """(the stop's latency at `target`'s follower, leaks, HTTP answer time) of one stop command."""
    gen.call("window", True)
    time.sleep(0.1)
    t_req = _answered(post, what)
    t_resp = clock()
    time.sleep(0.5)
    t_end = clock()
    res = gen.call("end", 0.0)[target]
    lat, leak = stop_latency(res, t_req, t_resp, t_end)
    return lat, leak, t_resp - t_req


def timed_start(gen: Any, target: str, post: Callable[[], tuple[int, Any]], what: str) -> tuple[float, float]:
    """(the first reference at `target`'s follower after the command, HTTP answer time)."""
    gen.call("window", True)
    time.sleep(0.05)
    t_req = _answered(post, what)
    ans = clock() - t_req
    time.sleep(0.2)
    res = gen.call("end", 0.05)[target]
    return first_arrival(res, t_req), ans


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--tries", type=int, default=None, help="tries of each command (default 30; --quick 5)")
    ap.add_argument("--rate", type=float, default=1000.0, help="leader rate, Hz")
    ap.add_argument("--quick", action="store_true")
    add_flight_args(ap)
    a = ap.parse_args()
    tries = a.tries if a.tries is not None else (5 if a.quick else 30)

    flight = Flight(mavlink_rates=a.mavlink_rates)
    gen, p = flight.gen, flight.product
    names = [f"{c} via {w}" for w in ("relay", "API") for c in ("estop", "disable", "enable")]
    act: dict[str, list[float]] = {n: [] for n in names}
    answer: dict[str, list[float]] = {n: [] for n in names}
    base: dict[str, list[float]] = {"stop": [], "start": []}
    base_answer: dict[str, list[float]] = {"stop": [], "start": []}
    leaks = 0
    try:
        flight.start_teleop(a.rate)
        url = p.state()["urls"].get("teleop_commands")
        if not url:
            raise SystemExit("bench: the product has no relay command port (urls.teleop_commands)")
        relay_port = int(url.split("://", 1)[1].split("/", 1)[0].rsplit(":", 1)[1])
        via: dict[str, Callable[[str], Callable[[], tuple[int, Any]]]] = {
            "relay": lambda path: partial(http, relay_port, "POST", path, {}),
            "API": lambda path: partial(p.post, path)}
        for i in range(tries):
            for w, post in via.items():
                for stop, path in (("estop", "/api/estop"), ("disable", "/api/teleop/disable")):
                    wait_for("tracking", lambda: p.state()["teleop"]["state"] == "tracking", 30, 0.05)
                    time.sleep(0.2)
                    lat, leak, ans = timed_stop(gen, "product", post(path), f"{path} via {w}")
                    act[f"{stop} via {w}"].append(lat)
                    answer[f"{stop} via {w}"].append(ans)
                    leaks += leak
                    # enable again: the first (aligning) reference at the follower
                    lat, ans = timed_start(gen, "product", post("/api/teleop/enable"), f"enable via {w}")
                    act[f"enable via {w}"].append(lat)
                    answer[f"enable via {w}"].append(ans)
            # the baseline: the minimal relay's own HTTP stop and start, timed the same way
            port = flight.baseline_http
            assert port is not None
            lat, _, ans = timed_stop(gen, "baseline", partial(http, port, "POST", "/stop", {}), "/stop")
            base["stop"].append(lat)
            base_answer["stop"].append(ans)
            lat, ans = timed_start(gen, "baseline", partial(http, port, "POST", "/start", {}), "/start")
            base["start"].append(lat)
            base_answer["start"].append(ans)
            log(f"try {i + 1}/{tries}: " + ", ".join(f"{n} {act[n][-1] * 1e3:.1f} ms" for n in names)
                + f"; baseline stop {base['stop'][-1] * 1e3:.1f} ms, start {base['start'][-1] * 1e3:.1f} ms")
        print()
        print(f"HTTP call -> relay acting, seen at the follower (leader {a.rate:g} Hz: to within "
              f"{1e3 / a.rate:g} ms), product under flight load, {tries} tries")
        print("(a shared 2-core machine: figures are noisy)")
        print("(via relay: the relay process's own command port, what the dashboard and the client "
              "use; via API: POST to the main process's API)")
        print(f"{'command':>18} {'n':>4} {'p50 ms':>7} {'p99 ms':>7} {'max ms':>7} "
              f"{'HTTP answer p50 / p99 ms':>26}   {'p50 / p99 vs baseline':>22}")
        ok = True
        rows = [(n, act[n], answer[n], "start" if n.startswith("enable") else "stop") for n in names]
        rows += [("baseline stop", base["stop"], base_answer["stop"], None),
                ("baseline start", base["start"], base_answer["start"], None)]
        for name, vals, hs, vs in rows:
            xs = [x for x in vals if x == x]
            missing = len(vals) - len(xs)
            ratio = ""
            if vs is not None:
                bs = [x for x in base[vs] if x == x]
                ratio = f"{pct(xs, 50) / pct(bs, 50):.2f}x / {pct(xs, 99) / pct(bs, 99):.2f}x" if bs else "-"
            print(f"{name:>18} {len(xs):>4} {fmt(pct(xs, 50) * 1e3, 1):>7} {fmt(pct(xs, 99) * 1e3, 1):>7} "
                  f"{fmt(max(xs, default=float('nan')) * 1e3, 1):>7} "
                  f"{fmt(pct(hs, 50) * 1e3, 1):>12} / {fmt(pct(hs, 99) * 1e3, 1):<8}   {ratio:>22}"
                  + (f" ({missing} never acted)" if missing else "")
                  + (" (after an estop and after a disable)" if name.startswith("enable") else ""))
            if vs is not None and name.endswith("relay"):
                ok &= missing == 0 and pct(xs, 99) < 0.010
        print()
        print("goal (issue 11), the dashboard's and the client's path:")
        for name in names[:3]:
            xs = [x for x in act[name] if x == x]
            v = pct(xs, 99)
            print(check(f"{name} p99 < 10 ms", v < 0.010 and len(xs) == len(act[name]), f"{fmt(v * 1e3, 1)} ms"))
        print(check("no sample sent > 10 ms after a stop's answer forwarded", leaks == 0, f"{leaks} leaked"))
        print("against the floor on this machine at this moment (the baseline, same load):")
        for name, vs in zip(names[:3], ("stop", "stop", "start"), strict=True):
            xs, bs = [x for x in act[name] if x == x], [x for x in base[vs] if x == x]
            r = pct(xs, 99) / pct(bs, 99) if bs else float("nan")
            print(check(f"{name} p99 <= 1.5x the baseline's", r <= 1.5, f"{r:.2f}x"))
        print(f"overall: {'PASS' if ok and leaks == 0 else 'FAIL'}")
        return 0
    except KeyboardInterrupt:
        log("interrupted: cleaning up")
        return 130
    finally:
        flight.close(a.keep)


if __name__ == "__main__":
    sys.exit(main())
