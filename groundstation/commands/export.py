"""Export topics of a recorded log to CSV (one row per message, fields flattened to columns:
`position[0]`, `alpha[1]`, ...), or the raw MAVLink stream to a `.tlog` for MAVProxy, QGC or
MAVExplorer. `--list` shows the topics in the log with their message counts.
"""

from __future__ import annotations

import argparse
import sys

HELP = "export topics of an MCAP log to CSV (or the MAVLink stream to .tlog)"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("file", metavar="FILE.mcap", help="a log written by --record")
    p.add_argument("--topic", action="append", default=[], metavar="T",
                   help="a topic or glob (link/*); repeatable")
    p.add_argument("-o", "--output", metavar="FILE.csv", help="CSV output (- for stdout)")
    p.add_argument("--tlog", metavar="FILE.tlog", help="write mavlink/raw as a telemetry log")
    p.add_argument("--list", action="store_true", help="list the topics and counts")
    p.add_argument("--strict", action="store_true", help="a truncated log is an error too")


def main(args: argparse.Namespace) -> int:
    from .. import report as export
    from ..report import LogError

    try:
        if args.list:
            for topic, count in export.topic_counts(args.file, strict=args.strict).items():
                print(f"{count:9d}  {topic}")
            return 0
        if not args.tlog and not (args.topic and args.output):
            print("groundstation export: give --topic T ... -o FILE.csv, --tlog FILE, or --list",
                  file=sys.stderr)
            return 2
        if args.tlog:
            n = export.to_tlog(args.file, args.tlog, strict=args.strict)
            print(f"{args.tlog}: {n} MAVLink packets", file=sys.stderr)
        if args.topic and args.output:
            n, warning = export.to_csv(args.file, args.topic, args.output, strict=args.strict)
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
