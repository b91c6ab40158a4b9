"""The `stabplat` command line: one entry point, one subcommand per job.

Each package registers its own subcommands (``register(subparsers)`` in its ``cli`` module), so
this module holds no domain logic. Heavy imports happen inside the handlers, never at import
time, so ``stabplat --help`` stays instant.
"""
from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Sequence
from importlib.metadata import PackageNotFoundError, version

__all__ = ["build_parser", "main"]

# Modules that contribute subcommands, in the order they appear in --help.
_COMMAND_MODULES = (
    "simulator.cli",  # sim
    "estimator.cli",  # estimate
    "evaluation.cli",  # eval
    "gateway.run_cli",  # run
    "gateway.security_cli",  # certs, zenoh-router-config
    "gateway.bench_cli",  # bench
    "gateway.viz_cli",  # export, allan
)


def _version() -> str:
    try:
        return version("stabplat")
    except PackageNotFoundError:  # running from a source tree that is not installed
        return "unknown"


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="stabplat",
        description=(
            "Host side of a three-axis stabilized platform: wire protocol, board simulator, "
            "attitude and drift estimator, and the Zenoh/REST gateway."
        ),
    )
    parser.add_argument("--version", action="version", version=f"stabplat {_version()}")
    subparsers = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in _COMMAND_MODULES:
        importlib.import_module(name).register(subparsers)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    handler = getattr(args, "func", None)
    if handler is None:
        parser.print_help()
        return 2
    try:
        return int(handler(args) or 0)
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
