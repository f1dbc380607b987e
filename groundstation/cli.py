"""`groundstation` command line: one sub-command a module in `groundstation/commands/`."""

from __future__ import annotations

import argparse
import importlib
import logging
import sys

from groundstation import __version__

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
]

EPILOG = """\
quick start:
  groundstation demo                      simulated aircraft + ground station, open the printed URL
  groundstation sim & groundstation run   the same, as two processes on the default ports
  groundstation run --mavlink /dev/ttyACM0,115200 --mqtt mqtt://192.168.1.10:1883
                                          a real aircraft (see README: 'Flying a real aircraft')

the endpoint flags of `run` and `demo` can also be set in a TOML file (--config FILE) or as
GROUNDSTATION_<NAME> (GROUNDSTATION_HTTP=0.0.0.0:8000); a flag wins over the environment, which
wins over the file. `sim`, `vsl-node` and `mocap-bridge` read flags and their own --config table
only (they are the aircraft's side: the ground station's environment does not describe them).
docs/configuration.md has every key.
"""


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="groundstation",
        description="Ground station for long-reach aerial manipulation with a Variable Stiffness Link.",
        epilog=EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("-v", "--verbose", action="count", default=0, help="more log output (-vv: debug)")
    parser.add_argument("--version", action="version", version=f"groundstation {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for name, module_name in COMMANDS:
        module = importlib.import_module(module_name)
        p = sub.add_parser(
            name, help=module.HELP, description=module.__doc__, epilog=getattr(module, "EPILOG", None),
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
