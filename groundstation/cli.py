"""`groundstation` command line: one sub-command a module in `groundstation/commands/`."""

from __future__ import annotations

import argparse
import importlib
import logging
import sys

COMMANDS = [
    ("run", "groundstation.commands.run"),
    ("sim", "groundstation.commands.sim"),
    ("demo", "groundstation.commands.demo"),
    ("vsl-node", "groundstation.commands.vsl_node"),
    ("mocap-bridge", "groundstation.commands.mocap_bridge"),
    ("replay", "groundstation.commands.replay"),
    ("report", "groundstation.commands.report"),
    ("export", "groundstation.commands.export"),
    ("mission", "groundstation.commands.mission"),
    ("fleet", "groundstation.commands.fleet"),
]

EPILOG = """\
quick start:
  groundstation demo                      simulated aircraft + ground station, open the printed URL
  groundstation sim & groundstation run   the same, as two processes on the default ports
  groundstation run --mavlink /dev/ttyACM0,115200 --mqtt mqtt://192.168.1.10:1883
                                          a real aircraft (see README: 'Flying a real aircraft')

every endpoint flag can also be set in a TOML file (--config FILE) or GROUNDSTATION_<NAME>;
a flag wins over the environment, which wins over the file.
"""


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="groundstation",
        description="Ground station for long-reach aerial manipulation with a Variable Stiffness Link.",
        epilog=EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("-v", "--verbose", action="count", default=0, help="more log output (-vv: debug)")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for name, module_name in COMMANDS:
        module = importlib.import_module(module_name)
        p = sub.add_parser(
            name, help=module.HELP, description=module.__doc__,
            formatter_class=argparse.RawDescriptionHelpFormatter,
        )
        module.add_arguments(p)
        p.set_defaults(_main=module.main)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    level = logging.WARNING - 10 * min(args.verbose, 2) + (10 if args.verbose == 0 else 0)
    logging.basicConfig(level=min(level, logging.INFO) if args.verbose else logging.INFO,
                        format="%(asctime)s %(levelname)-7s %(name)s: %(message)s", datefmt="%H:%M:%S")
    if args.verbose >= 2:
        logging.getLogger().setLevel(logging.DEBUG)
    from groundstation.core.config import ConfigError

    try:
        return int(args._main(args) or 0)
    except ConfigError as exc:
        print(f"groundstation {args.command}: configuration error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
