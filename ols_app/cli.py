"""The `ols` command line: one sub-command per module in `ols_app.commands`."""
from __future__ import annotations

import argparse
import importlib
import sys

# Each module defines register(subparsers) -> None, adding its parser(s) with
# set_defaults(func=callable(args) -> int).
COMMAND_MODULES = (
    "ols_app.commands.precision",
    "ols_app.commands.placement",
    "ols_app.commands.deployment",
    "ols_app.commands.gps",
    "ols_app.commands.emulate",
    "ols_app.commands.sim",
    "ols_app.commands.worker",
    "ols_app.commands.console",
    "ols_app.commands.keys",
    "ols_app.commands.fuse",
    "ols_app.commands.vision",
)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="ols",
        description="Optical Localization System: passive localization of distant aerial "
        "objects by triangulating the bearings of pan-tilt camera stations.",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in COMMAND_MODULES:
        importlib.import_module(name).register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    try:
        return int(args.func(args) or 0)
    except BrokenPipeError:  # output piped into `head` and the like
        sys.stderr.close()
        return 0
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130
    except Exception as exc:  # a user-facing error: say what, not a traceback
        from ols_app.errors import OlsError

        if isinstance(exc, OlsError):
            print(f"ols {args.command}: error: {exc}", file=sys.stderr)
            return 1
        raise


if __name__ == "__main__":
    sys.exit(main())
