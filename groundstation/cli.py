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
    ("fleet", "groundstation.commands.fleet"),
    ("sweep", "groundstation.commands.sweep"),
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
    verbose = argparse.ArgumentParser(add_help=False)
    verbose.add_argument("-v", "--verbose", action="count", default=argparse.SUPPRESS,
                         help="more log output: -v debug for the ground station, -vv for every library")
    parser.add_argument("-v", "--verbose", action="count", default=0,
                        help="more log output: -v debug for the ground station, -vv for every library")
    parser.add_argument("--version", action="version", version=f"groundstation {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for name, module_name in COMMANDS:
        module = importlib.import_module(module_name)
        p = sub.add_parser(
            name, help=module.HELP, description=module.__doc__, epilog=getattr(module, "EPILOG", None),
            parents=[verbose],
            formatter_class=argparse.RawDescriptionHelpFormatter,
        )
        module.add_arguments(p)
        p.set_defaults(_main=module.main)
    return parser


OUR_LOGGERS = ("groundstation",)  # devices/ and sim/ log as groundstation.devices.*, groundstation.sim.*


def configure_logging(verbose: int) -> None:
    """INFO by default; `-v`: DEBUG for our packages; `-vv`: DEBUG for every library too.

    Args:
        verbose: how many `-v` were given (before or after the sub-command).
    """
    logging.basicConfig(level=logging.DEBUG if verbose >= 2 else logging.INFO, force=True,
                        format="%(asctime)s %(levelname)-7s %(name)s: %(message)s", datefmt="%H:%M:%S")
    for name in OUR_LOGGERS:
        logging.getLogger(name).setLevel(logging.DEBUG if verbose >= 1 else logging.NOTSET)


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    configure_logging(args.verbose)
    from groundstation.core.config import ConfigError  # lazy: start-up speed (see commands/)

    try:
        return int(args._main(args) or 0)
    except ConfigError as exc:
        print(f"groundstation {args.command}: configuration error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
