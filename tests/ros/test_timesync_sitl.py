"""The autopilot's boot clock on ours (vehicle/timesync.py), against the real ArduCopter SITL:
TIMESYNC probes answered, the boot epoch in the recording's metadata (`autopilot_clock`,
`groundstation export --clock`), and the autopilot's own `time_boot_ms` stamps put on our clock
by it land where we received them (never before they were sent, and on average within a
packet's few milliseconds). SITL runs at speed 1: its boot clock is simulated time."""

from __future__ import annotations

import csv
import math
import statistics
import time
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import pytest

from groundstation import cli
from groundstation.app import GroundStation
from groundstation.core.config import Config
from groundstation.recording.autopilot_time import clock_from_tlog
from groundstation.vehicle.timesync import BootClock
from tests.support.ports import free_udp_port
from tests.support.sitl import SITL_SKIP, sitl_process
from tests.support.waiting import wait_until_async


class _Mav:
    def timesync_encode(self, tc1: int, ts1: int) -> Any:
        return SimpleNamespace(tc1=tc1, ts1=ts1)


def test_the_estimate_is_the_shortest_round_trips_and_strangers_are_ignored() -> None:
    c = BootClock()
    boot = 1_800_000_000_000_000_000  # our Unix ns at the autopilot's boot
    # a probe with a 10 ms round trip, then one delayed 200 ms one way (queued): the first holds
    for sent, up, down in ((boot + 5 * 10**9, 5_000_000, 5_000_000), (boot + 6 * 10**9, 200_000_000, 1_000_000)):
        p = c.probe(_Mav(), sent)
        est = c.on_timesync(SimpleNamespace(tc1=sent + up - boot, ts1=p.ts1), sent + up + down)
        assert est is not None
    assert est is not None
    assert est.boot_unix_s == pytest.approx(boot / 1e9, abs=1e-6) and est.rtt_ms == pytest.approx(10.0)
    assert est.samples == 2
    # the autopilot's own request (tc1 0) and an answer to a probe we never sent: no estimate
    assert c.on_timesync(SimpleNamespace(tc1=0, ts1=123), boot + 7 * 10**9) is None
    assert c.on_timesync(SimpleNamespace(tc1=5, ts1=boot + 1), boot + 7 * 10**9) is None
    c.on_system_time(SimpleNamespace(time_unix_usec=1_800_000_100_000_000, time_boot_ms=100_000))
    st = c.state()
    assert st is not None and st.system_boot_unix_s == pytest.approx(1_800_000_000.0)


@pytest.mark.slow
@SITL_SKIP
@pytest.mark.timeout(240)
async def test_the_boot_clock_offset_against_arducopter_sitl(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    port = free_udp_port()
    path = tmp_path / "sitl.mcap"
    cfg = Config(mavlink=f"udpin:127.0.0.1:{port}", http="127.0.0.1:0", mavlink_out=[], record=str(path))
    gs = GroundStation(cfg, services=["groundstation.vehicle", "groundstation.recording"])
    await gs.start()
    svc = gs.services["vehicle"]
    stamped: list[tuple[float, int]] = []  # (our receive time, the autopilot's time_boot_ms)
    handler = svc._handlers["ATTITUDE"]

    def on_attitude(m: Any, now: float) -> None:
        stamped.append((now, int(m.time_boot_ms)))
        handler(m, now)
    svc._handlers["ATTITUDE"] = on_attitude
    proc = sitl_process(port, speedup=1).start()
    try:
        await wait_until_async(lambda: svc.connected, 90, "SITL's heartbeat")
        await wait_until_async(lambda: svc.clock.samples >= 8 and len(stamped) > 200, 90,
                               "8 TIMESYNC answers and 200 ATTITUDE")
    finally:
        proc.stop()
        await gs.stop()
    est = svc.clock.state()
    assert est is not None and 0 < est.rtt_ms < 250, est
    # ATTITUDE's time_boot_ms on our clock lands where we received it. Not exactly: SITL's
    # simulated clock runs a little off the wall clock (a few ms over these seconds, at speed 1),
    # and time_boot_ms is whole milliseconds; hence 20 ms, and 50 ms for the median lag
    lag = [now - (est.boot_unix_s + b / 1000.0) for now, b in stamped[-200:]]
    print(f"rtt {est.rtt_ms:.3f} ms; ATTITUDE lag min {min(lag) * 1e3:.1f} median "
          f"{statistics.median(lag) * 1e3:.1f} max {max(lag) * 1e3:.1f} ms")
    assert min(lag) > -(est.rtt_ms / 2000.0 + 0.02), (min(lag), est)
    assert abs(statistics.median(lag)) < 0.05 + est.rtt_ms / 2000.0, (statistics.median(lag), est)
    if not math.isnan(est.system_boot_unix_s):  # SITL's simulated GPS clock, where it has a fix
        assert abs(est.system_boot_unix_s - est.boot_unix_s) < 2.0
    # in the recording: the metadata and `export --clock`
    assert cli.main(["export", str(path), "--clock"]) == 0
    out = capsys.readouterr().out
    boot = float(out.split("boot_unix_s ", 1)[1].split()[0])
    assert abs(boot - est.boot_unix_s) < 0.05 and abs(boot - time.time()) < 3600
    # the exports: ATTITUDE's time_boot_ms on our clock as a CSV column (from the recording's
    # estimates and its mavlink/raw packets), and the same offset from the tlog alone (mavutil)
    csv_path = tmp_path / "att.csv"
    assert cli.main(["export", str(path), "--topic", "vehicle/attitude", "--autopilot-time", "-o", str(csv_path)]) == 0
    rows = [r for r in csv.DictReader(csv_path.read_text().splitlines()) if r["t_autopilot_wall"]]
    assert len(rows) > 200
    lag_csv = [float(r["log_time"]) - float(r["t_autopilot_wall"]) for r in rows]
    assert min(lag_csv) > -(est.rtt_ms / 2000.0 + 0.02), min(lag_csv)
    assert abs(statistics.median(lag_csv)) < 0.05 + est.rtt_ms / 2000.0, statistics.median(lag_csv)
    tlog = clock_from_tlog(path.with_suffix(".tlog"))
    assert tlog is not None and abs(tlog.boot_unix_s - boot) < 0.01, (tlog, boot)
