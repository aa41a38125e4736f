"""The ``ipalm`` command."""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence

from ipalm import __version__


def _store_arg(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--store",
        default=None,
        help="store URL (default: $IPALM_STORE, else sqlite:///./ipalm-data/ipalm.db)",
    )
    parser.add_argument(
        "--files",
        default=None,
        help="file store directory (default: $IPALM_FILES, else ./ipalm-data/files)",
    )


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of every ``ipalm`` subcommand."""
    parser = argparse.ArgumentParser(
        prog="ipalm",
        description="ipalm: a knowledge graph of physical object properties"
        " for robot manipulation.",
    )
    parser.add_argument("--version", action="version", version=f"ipalm {__version__}")
    commands = parser.add_subparsers(dest="command", metavar="COMMAND")

    serve = commands.add_parser("serve", help="run the GraphQL service (not implemented yet)")
    serve.add_argument("--host", default="127.0.0.1")
    serve.add_argument("--port", type=int, default=8000)
    serve.add_argument("--workers", type=int, default=1)
    _store_arg(serve)

    store = commands.add_parser("store", help="set up or inspect the store")
    store_commands = store.add_subparsers(dest="store_command", metavar="ACTION", required=True)
    setup = store_commands.add_parser("setup", help="create or migrate the schema (idempotent)")
    _store_arg(setup)
    stats = store_commands.add_parser("stats", help="print how many nodes of each kind exist")
    _store_arg(stats)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Run the ``ipalm`` command; returns the process exit code."""
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.command is None:
        parser.print_help()
        return 0
    if args.command == "serve":
        print(
            "ipalm serve: not implemented yet (it comes with the GraphQL-service issue)",
            file=sys.stderr,
        )
        return 2
    if args.command == "store":
        from ipalm.graph import IpalmError, open_store

        try:
            with open_store(args.store, args.files) as store:
                if args.store_command == "setup":
                    store.setup()
                    print(f"{store.backend} store is set up")
                else:
                    print(json.dumps(store.counts(), indent=2))
        except (IpalmError, ValueError) as exc:
            print(f"ipalm store: {exc}", file=sys.stderr)
            return 1
        return 0
    parser.error(f"unknown command {args.command}")
    return 2


if __name__ == "__main__":
    sys.exit(main())
