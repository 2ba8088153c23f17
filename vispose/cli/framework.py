"""The one command-line boilerplate shared by ``vispose`` and ``uwhandles``.

Subcommands are modules named ``cmd_<name>.py`` inside a CLI package. Each defines

* ``NAME`` (the subcommand, e.g. ``"camera-info"``), ``HELP`` (one line), ``EXAMPLE`` (a command);
* ``add_arguments(parser)``;
* ``run(args) -> int``.

They are found automatically. Heavy imports (GL, GTSAM, torch) belong inside ``run`` so that
``--help`` stays fast. A :class:`~vispose.errors.VisposeError` becomes one line on stderr and
exit status 2; any other exception a short message with the path of a full log, status 1.
"""

from __future__ import annotations

import argparse
import datetime
import importlib
import os
import pkgutil
import sys
import tempfile
import traceback
from collections.abc import Sequence
from pathlib import Path
from types import ModuleType

from vispose import __version__
from vispose.errors import VisposeError
from vispose.progress import set_quiet


def _command_modules(package: str) -> list[ModuleType]:
    pkg = importlib.import_module(package)
    mods = []
    for info in sorted(pkgutil.iter_modules(pkg.__path__), key=lambda i: i.name):
        if info.name.startswith("cmd_"):
            mods.append(importlib.import_module(f"{package}.{info.name}"))
    return mods


def build_parser(prog: str, package: str, description: str) -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog=prog, description=description)
    parser.add_argument("--version", action="version", version=f"{prog} {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for mod in _command_modules(package):
        epilog = f"example:\n  {mod.EXAMPLE}" if getattr(mod, "EXAMPLE", None) else None
        p = sub.add_parser(
            mod.NAME,
            help=mod.HELP,
            description=mod.HELP,
            epilog=epilog,
            formatter_class=argparse.RawDescriptionHelpFormatter,
        )
        p.add_argument("--quiet", "-q", action="store_true", help="no progress bars or status lines")
        mod.add_arguments(p)
        p.set_defaults(_run=mod.run)
    return parser


def _log_path(prog: str) -> Path:
    base = Path(os.environ.get("XDG_CACHE_HOME", Path.home() / ".cache")) / prog / "logs"
    try:
        base.mkdir(parents=True, exist_ok=True)
    except OSError:
        base = Path(tempfile.gettempdir())
    stamp = datetime.datetime.now().strftime("%Y%m%d-%H%M%S")
    return base / f"{prog}-{stamp}-{os.getpid()}.log"


def run_cli(prog: str, package: str, description: str, argv: Sequence[str] | None = None) -> int:
    """Parse ``argv`` and run the chosen subcommand; returns the exit status."""
    parser = build_parser(prog, package, description)
    args = parser.parse_args(argv)
    if not getattr(args, "_run", None):
        parser.print_help()
        return 2
    set_quiet(getattr(args, "quiet", False))
    try:
        return int(args._run(args) or 0)
    except VisposeError as exc:
        print(f"{prog}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"{prog}: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:
        return 1
    except Exception as exc:  # an internal error: short message, full log on disk
        log = _log_path(prog)
        try:
            log.write_text(traceback.format_exc(), encoding="utf-8")
            where = f"; full log: {log}"
        except OSError:
            where = ""
        print(f"{prog}: internal error: {type(exc).__name__}: {exc}{where}", file=sys.stderr)
        return 1


def add_allow_outside(
    parser: argparse.ArgumentParser,
    what: str = "input paths outside the project file's folder",
    trusted: str = "project files",
) -> None:
    """The ``--allow-outside`` flag (:func:`vispose.io_utils.resolve_inside`): accept ``what``,
    meant only for ``trusted`` the user trusts."""
    parser.add_argument("--allow-outside", action="store_true", help=f"accept {what} (only for {trusted} you trust)")


def parse_floats(text: str, n: int | None = None, what: str = "value") -> list[float]:
    """Parse ``"1,2,3"`` into floats (argparse ``type=`` helper); ``n`` checks the count."""
    try:
        vals = [float(v) for v in text.replace(" ", "").split(",") if v != ""]
    except ValueError:
        raise argparse.ArgumentTypeError(f"{what} must be comma-separated numbers, got {text!r}") from None
    if n is not None and len(vals) != n:
        raise argparse.ArgumentTypeError(f"{what} needs {n} comma-separated numbers, got {len(vals)}")
    return vals
