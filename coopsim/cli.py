"""The ``coopsim`` command line.

Each subcommand lives in ``coopsim/commands/<name>.py`` and exposes ``register(subparsers)``, which adds
its parser and sets ``func`` to a callable ``(args) -> int``. User errors raise
:class:`coopsim.errors.CoopsimError` (or a subclass) and exit with status 2 and a one-paragraph message.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import os
import sys
from collections.abc import Sequence

from coopsim import __version__
from coopsim.errors import CoopsimError

#: subcommand modules, in the order they appear in ``--help``
COMMANDS: tuple[str, ...] = ("scenario", "review", "serve", "eval", "run")

log = logging.getLogger("coopsim")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="coopsim",
        description="Cooperative ground+aerial robot team for search and rescue on a shared topological map.",
    )
    parser.add_argument("--version", action="version", version=f"coopsim {__version__}")
    _add_log_options(parser, default=0)
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in COMMANDS:
        importlib.import_module(f"coopsim.commands.{name}").register(sub)
    for command in _subcommands(parser):
        # also after the command (`coopsim run X -v`); SUPPRESS keeps a flag given before it
        _add_log_options(command, default=argparse.SUPPRESS)
    return parser


def _add_log_options(parser: argparse.ArgumentParser, default: object) -> None:
    parser.add_argument(
        "-v", "--verbose", action="count", default=default, help="debug log output (default: info)"
    )
    parser.add_argument(
        "-q", "--quiet", action="store_true", default=default or False, help="only warnings and errors"
    )


def _subcommands(parser: argparse.ArgumentParser) -> list[argparse.ArgumentParser]:
    """Every (nested) subcommand parser of ``parser``."""
    out = []
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for child in action.choices.values():
                out += [child, *_subcommands(child)]
    return out


def _setup_logging(verbose: int, quiet: bool) -> None:
    level = logging.WARNING if quiet else (logging.DEBUG if verbose >= 1 else logging.INFO)
    logging.basicConfig(level=level, format="%(levelname)s %(name)s: %(message)s", stream=sys.stderr)


def _silence_pybullet_banner() -> None:
    """PyBullet's C module prints "pybullet build time: ..." once per process: on stderr at the first
    ``connect``, or on stdout at exit when nothing connected. Spend it here, on /dev/null: import
    pybullet and open and close one DIRECT client with descriptors 1 and 2 pointed at /dev/null."""
    if "pybullet" in sys.modules:
        return
    try:
        sys.stdout.flush()
        sys.stderr.flush()
        saved = (os.dup(1), os.dup(2))
    except (OSError, ValueError):  # no real descriptors (embedded, closed): leave the banner be
        return
    devnull = os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(devnull, 1)
        os.dup2(devnull, 2)
        import pybullet

        pybullet.disconnect(pybullet.connect(pybullet.DIRECT))
    finally:
        os.dup2(saved[0], 1)
        os.dup2(saved[1], 2)
        for fd in (*saved, devnull):
            os.close(fd)


def main(argv: Sequence[str] | None = None) -> int:
    _silence_pybullet_banner()
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):  # bare `coopsim`: usage on stderr, exit 2 (as argparse errors)
        parser.print_usage(sys.stderr)
        print("coopsim: error: a command is required (coopsim --help lists them)", file=sys.stderr)
        return 2
    _setup_logging(args.verbose, args.quiet)
    try:
        return int(args.func(args) or 0)
    except CoopsimError as exc:
        print(f"coopsim: error: {exc}", file=sys.stderr)
        return 2
    except BrokenPipeError:  # output piped into `head` & co.: stop quietly
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 0
    except OSError as exc:  # a path the user gave that cannot be read or written (e.g. an unwritable --out)
        log.debug("OS error", exc_info=True)
        print(f"coopsim: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("coopsim: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
