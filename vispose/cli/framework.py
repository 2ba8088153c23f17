"""The one command-line boilerplate shared by ``vispose`` and ``uwhandles``.

Subcommands are modules named ``cmd_<name>.py`` inside a CLI package. Each defines

* ``NAME`` (the subcommand, e.g. ``"camera-info"``), ``HELP`` (one line), ``EXAMPLE`` (a command);
* ``add_arguments(parser)``;
* ``run(args) -> int``.

They are found automatically. Heavy imports (GL, GTSAM, torch) belong inside ``run`` so that
``--help`` stays fast. A :class:`~vispose.errors.VisposeError` becomes one line on stderr and
exit status 2; any other exception a short message with the path of a full log, status 1.

The flags that several commands share are added by one helper each, so that they are spelled,
typed and documented the same everywhere: :func:`add_camera` (calibration file and
``--camera-name``), :func:`add_output` (``-o/--output``), :func:`add_models` (``--models``) and
:func:`add_workers` (``--workers``, default :data:`DEFAULT_WORKERS`). Spellings they replaced
stay accepted for one release as hidden aliases (``legacy=``), absent from ``--help``.
Values may start with a minus sign (``--T-cam-obj -0.7,0.1,...``): see :class:`CliParser`.

Every path a command reads or writes is declared where its argument is added (``add_camera``,
``add_models`` and ``add_output(kind=...)`` do it themselves; :func:`vispose.cli.paths.add_input`
and :func:`vispose.cli.paths.declare` for the rest; a module's optional ``named_inputs(args)``
lists what its input files name). Before ``run``, :func:`vispose.cli.paths.check_paths` refuses
an output that is, holds or lies inside an input, and an existing output of another kind than
the command writes.
"""

from __future__ import annotations

import argparse
import contextlib
import datetime
import errno
import importlib
import math
import os
import pkgutil
import re
import signal
import sys
import tempfile
import traceback
from collections.abc import Callable, Sequence
from pathlib import Path
from types import ModuleType
from typing import Any

from vispose import __version__
from vispose.cli.paths import ANY_FILE, FILE, OutputKind, add_flag, check_paths, declare, mark_folder_outputs
from vispose.errors import VisposeError
from vispose.progress import set_progress, set_quiet


def _command_modules(package: str) -> list[ModuleType]:
    pkg = importlib.import_module(package)
    mods = []
    for info in sorted(pkgutil.iter_modules(pkg.__path__), key=lambda i: i.name):
        if info.name.startswith("cmd_"):
            mods.append(importlib.import_module(f"{package}.{info.name}"))
    return mods


class CliParser(argparse.ArgumentParser):
    """``argparse.ArgumentParser`` that takes ``-0.7,0.1,0.5`` as a value, not as an option.

    argparse only recognises ``-1`` and ``-1.5`` as negative numbers, so a comma-separated
    list starting with a negative value (``--T-cam-obj -0.7,0.1,0.5,1,0,0,0``) failed with
    "expected one argument". Anything starting with ``-`` and a digit (or ``-.`` and a digit)
    is a value here, as in Python 3.13's argparse; no flag of ours starts that way.
    Subparsers inherit the class (``add_subparsers`` uses ``type(self)``).
    """

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self._negative_number_matcher = re.compile(r"^-\.?\d")


def build_parser(prog: str, package: str, description: str) -> argparse.ArgumentParser:
    parser = CliParser(prog=prog, description=description)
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
        p.add_argument(
            "--progress", action="store_true", help="progress bars even when stderr is not a terminal (e.g. a log file)"
        )
        mod.add_arguments(p)
        p.set_defaults(_run=mod.run, _named_inputs=getattr(mod, "named_inputs", None))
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
    set_progress(getattr(args, "progress", False))
    previous = _stop_on_sigterm()
    checked = False
    try:
        check_paths(args)  # no output over an input, nor over something that is not ours
        checked = True
        mark_folder_outputs(args)  # a folder reused is ours from the start (a kill keeps it so)
        return int(args._run(args) or 0)
    except VisposeError as exc:
        print(f"{prog}: error: {exc}", file=sys.stderr)
        return 2
    except _Terminated:
        print(f"{prog}: terminated", file=sys.stderr)
        return 143
    except KeyboardInterrupt:
        print(f"{prog}: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:
        return 1
    except OSError as exc:
        if exc.errno not in _ENVIRONMENT_ERRNOS:
            return _internal_error(prog, exc)
        where = f"{exc.filename}: " if exc.filename else ""
        print(
            f"{prog}: error: {where}{exc.strerror} (free space or fix the permissions, then run again)", file=sys.stderr
        )
        return 2
    except Exception as exc:  # an internal error: short message, full log on disk
        return _internal_error(prog, exc)
    finally:
        if checked:
            with contextlib.suppress(OSError):
                mark_folder_outputs(args)  # what the run created, however it ended
        if previous is not None:
            signal.signal(signal.SIGTERM, previous)


#: OSErrors of the machine, not of our code: a full disk, a read-only folder, no permission.
#: They are one line naming the file (exit 2), like bad input.
_ENVIRONMENT_ERRNOS = frozenset(
    {errno.ENOSPC, errno.EDQUOT, errno.EROFS, errno.EACCES, errno.EPERM, errno.EFBIG, errno.EIO}
)


def _internal_error(prog: str, exc: BaseException) -> int:
    """A short message and the path of a full log on disk; exit status 1."""
    log = _log_path(prog)
    try:
        log.write_text(traceback.format_exc(), encoding="utf-8")
        where = f"; full log: {log}"
    except OSError:
        where = ""
    print(f"{prog}: internal error: {type(exc).__name__}: {exc}{where}", file=sys.stderr)
    return 1


class _Terminated(KeyboardInterrupt):
    """SIGTERM, raised in the main thread so that ``with`` blocks unwind: worker pools are
    terminated and temporaries removed, as for Ctrl-C (the default action would end the process
    at once, leaving workers to print broken-pipe tracebacks)."""


def _raise_terminated(signum: int, frame: Any) -> None:
    raise _Terminated()


def _stop_on_sigterm() -> Any:
    """Install :func:`_raise_terminated` for SIGTERM where nobody else handles it; returns the
    handler to restore (``None`` when none was installed)."""
    import threading

    if threading.current_thread() is not threading.main_thread():
        return None
    if signal.getsignal(signal.SIGTERM) is not signal.SIG_DFL:
        return None
    return signal.signal(signal.SIGTERM, _raise_terminated)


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
    if not all(math.isfinite(v) for v in vals):
        raise argparse.ArgumentTypeError(f"{what} must be finite numbers, got {text!r}")
    return vals


def number(
    what: str,
    *,
    min: float | None = None,
    max: float | None = None,
    positive: bool = False,
    integer: bool = False,
) -> Callable[[str], Any]:
    """An argparse ``type=`` for a finite number (``integer``: a whole one) within the inclusive
    bounds ``min``/``max`` (``positive``: > 0). NaN, infinity and out-of-range values are refused
    with a message naming the flag ``what`` and the range."""
    parts = (["> 0"] if positive else []) + ([f">= {min:g}"] if min is not None else [])
    parts += [f"<= {max:g}"] if max is not None else []
    want = ("an integer" if integer else "a finite number") + (" " + " and ".join(parts) if parts else "")

    def convert(text: str) -> Any:
        try:
            v: Any = int(text) if integer else float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{what} must be {want}, got {text!r}") from None
        bad = not math.isfinite(v) or (positive and v <= 0)
        if bad or (min is not None and v < min) or (max is not None and v > max):
            raise argparse.ArgumentTypeError(f"{what} must be {want}, got {text!r}")
        return v

    convert.__name__ = "integer" if integer else "number"  # argparse's "invalid <name> value"
    return convert


def image_size(
    what: str, *, square: bool = False, min_size: tuple[int, int] = (1, 1), image_limit: bool = False
) -> Callable[[str], tuple[int, int]]:
    """An argparse ``type=`` for a size ``WxH`` (``square``: also ``N`` for ``NxN``; ``W,H``
    is read as ``WxH``) of whole numbers of at least ``min_size`` (``image_limit``: and at
    most :data:`vispose.sequence.MAX_IMAGE_PIXELS`, looked up when parsing, so that starting
    the CLI does not import OpenCV), refused with a message naming ``what``."""
    form = "N or WxH" if square else "WxH"

    def convert(text: str) -> tuple[int, int]:
        parts = text.lower().replace(",", "x").split("x")
        try:
            vals = [int(p) for p in parts]
        except ValueError:
            raise argparse.ArgumentTypeError(f"{what} must be {form}, got {text!r}") from None
        if len(vals) not in ((1, 2) if square else (2,)):
            raise argparse.ArgumentTypeError(f"{what} must be {form}, got {text!r}")
        w, h = vals[0], vals[-1]
        if w < min_size[0] or h < min_size[1]:
            raise argparse.ArgumentTypeError(f"{what} must be at least {min_size[0]}x{min_size[1]}, got {text!r}")
        if image_limit:
            from vispose.sequence import MAX_IMAGE_PIXELS

            if w * h > MAX_IMAGE_PIXELS:
                raise argparse.ArgumentTypeError(f"{what} {w}x{h} is more than {MAX_IMAGE_PIXELS / 1e6:.0f} megapixels")
        return (w, h)

    convert.__name__ = "size"  # argparse's "invalid size value"
    return convert


# ---------------------------------------------------------------------------------------------
# the shared flag groups

#: ``--workers`` default of every command. The output is the same for any number of workers,
#: so the default only trades speed for resources: one process is the value that is right on
#: every machine (each extra worker is a spawned interpreter with its own EGL context, detector
#: and copies of the models, a second or two to start and its own memory: a loss on short
#: sequences, and ``os.cpu_count()`` overstates what containers and shared CI machines may
#: use), and it is the default of the library calls behind the commands (``export_coco``,
#: ``TagSlamOptions``, ``make_crops``). Long jobs ask for more with ``--workers N``.
DEFAULT_WORKERS = 1

#: a parser, a subparser or an argument group of one
Container = argparse._ActionsContainer


def add_camera(
    container: Container,
    *,
    required: bool = True,
    positional: bool = False,
    help: str = "camera calibration (Kalibr, TagSLAM, ROS, OpenCV, Basalt or VisPose file)",
    legacy_name: Sequence[str] = (),
) -> None:
    """The calibration file (``--camera FILE``, or a positional ``FILE`` where the command is
    about the file itself; dest ``camera``) and the entry in it (``--camera-name ENTRY``; dest
    ``camera_name``; ``None``: the file's only camera, else ``cam0``)."""
    if positional:
        action = container.add_argument("camera", metavar="FILE", help=help)
    else:
        action = container.add_argument("--camera", required=required, metavar="FILE", help=help)
    declare(container, action, input=FILE)
    add_flag(
        container,
        ["--camera-name"],
        legacy_name,
        metavar="ENTRY",
        help="camera entry in FILE (default: the only one, else cam0; e.g. fisheye, cam1)",
    )


def add_output(
    container: Container,
    *,
    help: str,
    metavar: str = "OUT",
    required: bool = True,
    default: Any = None,
    positional: bool = False,
    type: Any = None,
    legacy: Sequence[str] = (),
    kind: OutputKind = ANY_FILE,
) -> None:
    """What the command writes: ``-o/--output`` (dest ``output``). ``positional``: a bare
    ``OUT`` is accepted as well (one of the two is then required). ``kind``
    (:mod:`vispose.cli.paths`): what an existing OUT must be for the command to replace it (or
    write into it); OUT may never be, hold or lie in an input."""
    kwargs: dict[str, Any] = {"metavar": metavar, "help": help}
    if type is not None:
        kwargs["type"] = type
    if positional:
        group = container.add_mutually_exclusive_group(required=required)
        group.add_argument("output", nargs="?", default=argparse.SUPPRESS, **kwargs)
        kw = {**kwargs, "help": "the same as OUT"}
        declare(
            container, group.add_argument("-o", "--output", dest="output", default=argparse.SUPPRESS, **kw), output=kind
        )
        for flag in legacy:
            group.add_argument(
                flag, **{**kw, "dest": "output", "default": argparse.SUPPRESS, "help": argparse.SUPPRESS}
            )
        if not required:
            container.set_defaults(output=default)
        return
    declare(
        container,
        add_flag(container, ["-o", "--output"], legacy, required=required, default=default, **kwargs),
        output=kind,
    )


def add_models(
    container: Container,
    *,
    help: str = "models registry (models.yaml or models.txt); default: the shipped handles",
    type: Any = None,
    legacy: Sequence[str] = (),
) -> None:
    """The models registry: ``--models FILE`` (dest ``models``; ``None``: the shipped one)."""
    kwargs: dict[str, Any] = {"metavar": "FILE", "help": help}
    if type is not None:
        kwargs["type"] = type
    declare(container, add_flag(container, ["--models"], legacy, **kwargs), input=FILE)


def add_workers(container: Container, what: str = "processes working in parallel") -> None:
    """``--workers N`` (dest ``workers``), default :data:`DEFAULT_WORKERS`; check it in ``run``
    with :func:`workers`. ``what``: what the N processes do."""
    container.add_argument(
        "--workers",
        type=int,
        default=DEFAULT_WORKERS,
        metavar="N",
        help=f"{what} (default {DEFAULT_WORKERS}; the output is the same for any N)",
    )


def workers(args: argparse.Namespace) -> int:
    """``args.workers``, checked: a one-line error (exit status 2) unless it is at least 1."""
    n = int(args.workers)
    if n < 1:
        raise VisposeError(f"--workers must be at least 1, got {n}")
    return n


def positive_float(text: str) -> float:
    """argparse ``type=``: a finite number > 0 (``inf`` and ``nan`` refused)."""
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not (v > 0 and math.isfinite(v)):
        raise argparse.ArgumentTypeError(f"expected a finite positive number, got {text!r}")
    return v


def add_tag_detection(container: Container) -> None:
    """The AprilTag detector's settings and tag SLAM's detection filters, for every command that
    detects tags (``tagslam``, ``detect``); read them back with :func:`tag_detection`."""
    g = container.add_argument_group("tag detection")
    g.add_argument(
        "--decimate",
        type=number("--decimate", min=1, max=32),
        default=2.0,
        metavar="D",
        help="detector quad decimation, 1..32 (default 2)",
    )
    g.add_argument(
        "--refine-edges",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="the detector's edge refinement (default: on for decimated passes, off at full resolution)",
    )
    g.add_argument(
        "--no-small-tags",
        action="store_true",
        help="skip the full-resolution search for tags too small for --decimate",
    )
    g.add_argument(
        "--small-tag-budget",
        type=positive_float,
        default=0.05,
        metavar="FRACTION",
        help="largest fraction of a frame searched again at full resolution (default 0.05)",
    )
    g.add_argument("--no-refine", action="store_true", help="keep the detector's corners (no fisheye refinement)")
    g.add_argument("--max-hamming", type=int, default=2, metavar="N", help="most bit errors corrected (default 2)")
    g.add_argument(
        "--min-tag-area",
        type=positive_float,
        default=None,
        metavar="PX2",
        help="smallest tag (default 300 px² on a 2448x2048 image, scaled with the image area)",
    )
    g.add_argument(
        "--image-border",
        type=number("--image-border", min=0),
        default=None,
        metavar="PX",
        help="drop tags with a corner this close to the image edge (default 2 px at 2448x2048, scaled)",
    )
    g.add_argument(
        "--min-margin",
        type=number("--min-margin", min=0),
        default=0.0,
        metavar="M",
        help="smallest decision margin (default 0)",
    )
    g.add_argument(
        "--max-off-axis",
        type=number("--max-off-axis", positive=True, max=180),
        default=85.0,
        metavar="DEG",
        help="drop tags beyond this angle, 0..180 (default 85°)",
    )


def tag_detection(args: argparse.Namespace) -> tuple[Any, dict[str, Any]]:
    """The :class:`~vispose.tagslam.detector.DetectorSettings` and the
    :class:`~vispose.tagslam.filters.FilterSettings` fields of :func:`add_tag_detection`'s flags."""
    from vispose.tagslam.detector import DECODE_MAX_HAMMING, DetectorSettings

    if not 0 <= args.max_hamming <= DECODE_MAX_HAMMING:
        raise VisposeError(f"--max-hamming must be 0..{DECODE_MAX_HAMMING}, got {args.max_hamming}")
    if not 0 < args.small_tag_budget <= 1:
        raise VisposeError(f"--small-tag-budget must be a fraction in (0, 1], got {args.small_tag_budget}")
    detector = DetectorSettings(
        decimate=args.decimate,
        refine_edges=args.refine_edges,
        refine_corners=not args.no_refine,
        small_tags=not args.no_small_tags,
        small_tag_budget=args.small_tag_budget,
    )
    filters = {
        "max_hamming": args.max_hamming,
        "min_tag_area_px": args.min_tag_area,
        "image_border_px": args.image_border,
        "min_margin": args.min_margin,
        "max_off_axis_deg": args.max_off_axis,
    }
    return detector, filters
