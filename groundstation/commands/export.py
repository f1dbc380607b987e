"""Export topics of a recorded log to CSV (one row per message, fields flattened to columns:
`position[0]`, `alpha[1]`, ...), or the raw MAVLink stream to a `.tlog` for MAVProxy, QGC or
MAVExplorer, or to a ROS bag (`--format ros1 -o FLIGHT.bag`, `--format ros2 -o DIR`). The
log may itself be a ROS 1 `.bag` or a ROS 2 bag folder (`--topic-map` names its topics). `--list` shows the topics in the log with their message counts; `--repair OUT.mcap`
rewrites an interrupted recording (no footer) as a complete file other MCAP tools open.
"""

from __future__ import annotations

import argparse
import os
import sys

HELP = "export topics of an MCAP log to CSV, a ROS 1/ROS 2 bag, or the MAVLink stream to .tlog"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("file", metavar="FILE.mcap", help="a log written by --record (or a ROS bag; a .tlog for --clock)")
    p.add_argument("--format", choices=["csv", "ros1", "ros2"], default="csv",
                   help="-o as CSV (default), a ROS 1 .bag, or a ROS 2 bag folder (MCAP storage, CDR)")
    p.add_argument("--topic-map", metavar="FILE.toml",
                   help="for a ROS bag read in: which of its topics hold what (docs/recording.md)")
    p.add_argument("--topic", action="append", default=[], metavar="T",
                   help="a topic or glob (link/*); repeatable")
    p.add_argument("-o", "--output", metavar="FILE.csv", help="CSV output (- for stdout)")
    p.add_argument("--tlog", metavar="FILE.tlog", help="write mavlink/raw as a telemetry log")
    p.add_argument("--list", action="store_true", help="list the topics and counts")
    p.add_argument("--clock", action="store_true",
                   help="the autopilot's boot clock on ours (TIMESYNC): a time_boot_ms stamp's Unix time")
    p.add_argument("--autopilot-time", action="store_true",
                   help="the autopilot's own stamps (time_boot_ms) on our clock: a t_autopilot_wall "
                        "column (CSV), the tlog stamps, the ROS header stamps")
    p.add_argument("--repair", metavar="OUT.mcap",
                   help="rewrite an interrupted recording as a complete MCAP (for Foxglove, mcap readers)")
    p.add_argument("--strict", action="store_true",
                   help="a log without a footer (an interrupted recording) is an error too")
    p.add_argument("--salvage", action="store_true",
                   help="use a file cut inside a record (a partial copy) up to the cut")


def main(args: argparse.Namespace) -> int:
    from groundstation.recording import export
    from groundstation.recording.reader import LogError

    try:
        if args.format != "csv":
            return _to_bag(args)
        if (args.repair or args.tlog or args.clock or args.autopilot_time) \
                and (os.path.isdir(args.file) or args.file.endswith(".bag")):
            print(f"groundstation export: {args.file}: a ROS bag; --repair, --tlog, --clock and "
                  "--autopilot-time are for "
                  "our MCAP recordings (--list, --topic, --format work on bags)", file=sys.stderr)
            return 2
        if args.clock:
            return _clock(args)
        if args.list:
            for topic, count in export.topic_counts(args.file, strict=args.strict, salvage=args.salvage,
                                                    topic_map=args.topic_map).items():
                print(f"{count:9d}  {topic}")
            return 0
        if args.repair:
            n, where = export.repair(args.file, args.repair)
            print(f"{args.repair}: {n} messages" + (f" (the original {where.split(': ', 1)[1]})"
                                                    if where else ""), file=sys.stderr)
            return 0
        if not args.tlog and not (args.topic and args.output):
            print("groundstation export: give --topic T ... -o FILE.csv, --tlog FILE, --repair OUT.mcap "
                  "or --list", file=sys.stderr)
            return 2
        if args.tlog:
            n = export.to_tlog(args.file, args.tlog, strict=args.strict, salvage=args.salvage,
                               autopilot_time=args.autopilot_time)
            print(f"{args.tlog}: {n} MAVLink packets", file=sys.stderr)
        if args.topic and args.output:
            n, warning = export.to_csv(args.file, args.topic, args.output, strict=args.strict,
                                        salvage=args.salvage, topic_map=args.topic_map,
                                        autopilot_time=args.autopilot_time)
            if warning:
                print(f"groundstation export: warning: {warning}", file=sys.stderr)
            print(f"{args.output}: {n} rows", file=sys.stderr)
    except LogError as exc:
        print(f"groundstation export: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:
        print(f"groundstation export: {exc.filename or ''}: {exc.strerror}", file=sys.stderr)
        return 2
    return 0


def _to_bag(args: argparse.Namespace) -> int:
    """`--format ros1|ros2 -o OUT`: the log as a ROS bag, with a progress bar on stderr."""
    from groundstation.recording.reader import LogError, Progress

    if args.autopilot_time and (os.path.isdir(args.file) or args.file.endswith(".bag")):
        print(f"groundstation export: {args.file}: a ROS bag; --autopilot-time is for our MCAP recordings",
              file=sys.stderr)
        return 2
    if not args.output or args.output == "-":
        print(f"groundstation export: --format {args.format} needs -o "
              f"{'FILE.bag' if args.format == 'ros1' else 'DIR'}", file=sys.stderr)
        return 2
    try:
        from groundstation.ros.export import to_bag
    except ImportError:
        print("groundstation export: ROS bags need rosbags: pip install 'groundstation[ros]'", file=sys.stderr)
        return 2
    try:
        big = os.path.isfile(args.file) and os.path.getsize(args.file) > 5_000_000
    except OSError:
        big = False
    bar = Progress("exporting") if big or sys.stderr.isatty() else None
    try:
        counts, warning = to_bag(args.file, args.output, args.format, strict=args.strict,
                                 salvage=args.salvage, progress=bar, topic_map=args.topic_map,
                                 autopilot_time=args.autopilot_time)
    except LogError as exc:
        if bar:
            bar.end()
        print(f"groundstation export: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:
        if bar:
            bar.end()
        print(f"groundstation export: {exc.filename or ''}: {exc.strerror}", file=sys.stderr)
        return 2
    if bar:
        bar.end()
    if warning:
        print(f"groundstation export: warning: {warning}", file=sys.stderr)
    print(f"{args.output}: {sum(counts.values())} messages on {len(counts)} topics ({args.format})",
          file=sys.stderr)
    return 0


def _clock(args: argparse.Namespace) -> int:
    """`--clock`: the recording's `autopilot_clock` metadata (vehicle/timesync.py)."""
    from groundstation.recording.reader import LogReader

    if args.file.endswith(".tlog"):
        return _tlog_clock(args)
    reader = LogReader(args.file, args.strict, salvage=args.salvage)
    for _ in reader.messages(["vehicle/clock"]):
        pass  # the metadata records come with the messages; the last one holds
    c = reader.metadata.get("autopilot_clock")
    if not c:
        print(f"groundstation export: {args.file}: no autopilot clock in the recording (no TIMESYNC answer)",
              file=sys.stderr)
        return 2
    boot, rtt = float(c["boot_unix_s"]), float(c["rtt_ms"])
    print(f"boot_unix_s {boot:.6f}\nrtt_ms {rtt:.3f}\nsamples {c['samples']}\n"
          f"system_boot_unix_s {c.get('system_boot_unix_s', 'nan')}\n"
          f"# unix_s = boot_unix_s + time_boot_ms / 1000 (dataflash TimeUS / 1e6), within rtt_ms / 2")
    return 0


def _tlog_clock(args: argparse.Namespace) -> int:
    """`FLIGHT.tlog --clock`: the same, from the TIMESYNC answers the tlog holds (autopilot_time.py)."""
    from groundstation.recording.autopilot_time import clock_from_tlog

    if not os.path.isfile(args.file):
        print(f"groundstation export: {args.file}: no such file", file=sys.stderr)
        return 2
    c = clock_from_tlog(args.file)
    if c is None:
        print(f"groundstation export: {args.file}: no TIMESYNC answer in the tlog", file=sys.stderr)
        return 2
    print(f"boot_unix_s {c.boot_unix_s:.6f}\nrtt_ms {c.rtt_ms:.3f}\nsamples {c.samples}\n"
          f"system_boot_unix_s {c.system_boot_unix_s}\n"
          f"# unix_s = boot_unix_s + time_boot_ms / 1000 (dataflash TimeUS / 1e6), within rtt_ms / 2")
    return 0
