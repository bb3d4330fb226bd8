"""The ``dmp-impedance`` user command: one entry point with subcommands.

Each subcommand lives in its own module under :mod:`dmp_impedance.commands` and exposes
``register(subparsers)``, which adds an argparse sub-parser whose ``func`` default runs it
and returns an exit code. Expected errors (bad paths, bad files, bad values) raise
:class:`CliError` (or ValueError/OSError) and are printed as one line, exit code 1 (or the
exception's ``exit_code`` attribute: 2 for the usage errors of ``dmp-impedance ros``); ROS 2
security that was requested but cannot run
(:class:`~dmp_impedance.security.SecurityUnavailable`) is one line with exit code 2, as in the
nodes.
"""
from __future__ import annotations

import argparse
import importlib
import sys
from typing import Sequence

from dmp_impedance.security import SecurityUnavailable

#: subcommand modules, in the order `--help` lists them
SUBCOMMANDS = (
    "dmp_impedance.commands.demo",
    "dmp_impedance.commands.train",
    "dmp_impedance.commands.generalize",
    "dmp_impedance.commands.predict",
    "dmp_impedance.commands.sweep",
    "dmp_impedance.commands.robustness",
    "dmp_impedance.commands.calibrate",
    "dmp_impedance.commands.bag",
    "dmp_impedance.commands.plot",
    "dmp_impedance.commands.up",
    "dmp_impedance.commands.ros",
)


class CliError(Exception):
    """An expected, user-facing failure: printed as one line without a traceback."""


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="dmp-impedance",
        description="Learn variable-impedance skills (trajectory + stiffness DMPs) from sEMG "
        "demonstrations and run them on a (fake) Baxter over ROS 2.",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for name in SUBCOMMANDS:
        importlib.import_module(name).register(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except KeyboardInterrupt:
        print("dmp-impedance: interrupted", file=sys.stderr)
        return 130
    except (CliError, ValueError, OSError) as exc:
        print(f"dmp-impedance {args.command}: error: {exc}", file=sys.stderr)
        return int(getattr(exc, "exit_code", 1))
    except SecurityUnavailable as exc:   # ROS 2 security requested but not available (as the nodes)
        print(f"dmp-impedance {args.command}: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    # `python -m dmp_impedance.cli`: run the imported module's main, so that the CliError the
    # subcommands raise (dmp_impedance.cli.CliError) is the class caught here, not __main__'s
    from dmp_impedance.cli import main as _main

    sys.exit(_main())
