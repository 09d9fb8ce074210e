"""`kinect-mocap`: the command line for background (pipeline) use.

Each sub-command is a module in ``commands/`` with ``HELP``, ``add_arguments(parser)`` and
``run(args) -> int``; this file only dispatches, so a command's imports (bpy among them) load only
when that command runs.
"""
from __future__ import annotations

import argparse
import importlib
import sys

COMMANDS = ("bake", "rig", "track", "devices", "serve", "record", "oni-info")


class UserError(Exception):
    """Bad input the user can fix: printed as one clear line, exit status 2."""


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="kinect-mocap", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for name in COMMANDS:
        module = importlib.import_module(f"{__package__}.commands.{name.replace('-', '_')}")
        p = sub.add_parser(name, help=module.HELP, description=module.HELP)
        module.add_arguments(p)
        p.set_defaults(_run=module.run)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return int(args._run(args) or 0)
    except UserError as exc:
        print(f"kinect-mocap {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"kinect-mocap {args.command}: interrupted", file=sys.stderr)
        return 130
    finally:
        _ignore_late_signals()


def _ignore_late_signals() -> None:
    """The outcome is decided (outputs written or refused): a Ctrl-C or SIGTERM now would only break
    the interpreter's teardown (bpy unregisters its classes at exit) with a traceback."""
    import signal
    for sig in (signal.SIGINT, signal.SIGTERM):
        try:
            signal.signal(sig, signal.SIG_IGN)
        except (ValueError, OSError):   # not the main thread
            pass


if __name__ == "__main__":
    sys.exit(main())
