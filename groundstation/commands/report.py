"""Write a flight report from a recorded log: the paper's figures (PNG), `report.html`, and the
numbers in `metrics.json` plus CSV tables (transitions, segments, disturbances).

A log whose recording was interrupted (no footer) is reported up to where it ends, with a
warning (`--strict`: an error); a file cut inside a record or corrupt is an error (exit code 2)
naming what is wrong and at which byte (`--salvage` uses what comes before a cut).
"""

from __future__ import annotations

import argparse
import sys

HELP = "flight report (figures, report.html, metrics.json) from an MCAP log"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("file", metavar="FILE.mcap", help="a log written by --record (or a ROS bag)")
    p.add_argument("--topic-map", metavar="FILE.toml",
                   help="for a ROS 1 .bag or ROS 2 bag folder: which topics hold what (docs/recording.md)")
    p.add_argument("-o", "--output", metavar="DIR", required=True, help="output directory")
    p.add_argument("--strict", action="store_true",
                   help="a log without a footer (an interrupted recording) is an error too")
    p.add_argument("--salvage", action="store_true",
                   help="use a file cut inside a record (a partial copy) up to the cut")
    p.add_argument("--no-figures", action="store_true", help="only the numbers (faster)")
    p.add_argument("--progress", choices=["auto", "on", "off"], default="auto",
                   help="progress bar on stderr (auto: for logs over 5 MB)")


def main(args: argparse.Namespace) -> int:
    import os
    from pathlib import Path

    from groundstation.recording.reader import LogError, Progress
    from groundstation.report.report import write_report

    try:
        size = sum(p.stat().st_size for p in Path(args.file).iterdir()) if os.path.isdir(args.file) \
            else os.path.getsize(args.file)
    except OSError as exc:
        print(f"groundstation report: {args.file}: cannot open: {exc.strerror}", file=sys.stderr)
        return 2
    show = args.progress == "on" or (args.progress == "auto" and size > 5_000_000)
    bar = Progress("reading") if show else None
    try:
        metrics = write_report(args.file, args.output, strict=args.strict, progress=bar,
                               figures_too=not args.no_figures, salvage=args.salvage,
                               topic_map=args.topic_map)
    except LogError as exc:
        if bar:
            bar.end()
        print(f"groundstation report: {exc}", file=sys.stderr)
        return 2
    if bar:
        bar.end()
    if metrics.get("truncated"):
        print(f"groundstation report: warning: {metrics['truncated']}", file=sys.stderr)
    trans = metrics["transitions"]
    ratio = metrics["ratios"]["attitude_response_rigid_over_flexible"]
    print(f"{args.output}/report.html: {metrics['duration_s']:.1f} s, {len(trans)} transitions, "
          f"{len(metrics['disturbances'])} disturbances, attitude response rigid/flexible "
          f"{'n/a' if ratio is None else f'{ratio:.2f}'}")
    return 0
