"""Small boundary helpers: atomic writes and safe text reading."""

from __future__ import annotations

import contextlib
import json
import os
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import IO, Any

import yaml

from vispose.errors import VisposeError


@contextlib.contextmanager
def atomic_write(path: str | os.PathLike[str], mode: str = "w", encoding: str | None = "utf-8") -> Iterator[IO[Any]]:
    """Write ``path`` through a temporary file in the same folder, renamed over it on success.

    On any failure the temporary file is removed and the old ``path`` stays as it was.
    """
    target = Path(path)
    target.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{target.name}.", suffix=".tmp", dir=target.parent)
    try:
        if "b" in mode:
            f: IO[Any] = os.fdopen(fd, mode)
        else:
            f = os.fdopen(fd, mode, encoding=encoding, newline="")
        with f:
            yield f
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, target)
        with contextlib.suppress(OSError):  # make the rename durable
            dfd = os.open(target.parent, os.O_RDONLY)
            try:
                os.fsync(dfd)
            finally:
                os.close(dfd)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise


def save_json(path: str | os.PathLike[str], data: Any, *, indent: int | None = 1) -> None:
    """Atomically write ``data`` as JSON (keys in insertion order, deterministic)."""
    with atomic_write(path) as f:
        json.dump(data, f, indent=indent, allow_nan=False)
        f.write("\n")


def save_bytes(path: str | os.PathLike[str], data: bytes) -> None:
    """Atomically write bytes."""
    with atomic_write(path, "wb", encoding=None) as f:
        f.write(data)


def read_text(path: str | os.PathLike[str], what: str = "file") -> str:
    """Read a UTF-8 text file, with a clear error when missing or not text."""
    p = Path(path)
    if not p.exists():
        raise VisposeError(f"{what} not found", path=p, hint="check the path")
    if p.is_dir():
        raise VisposeError(f"expected a {what}, found a folder", path=p)
    try:
        return p.read_text(encoding="utf-8")
    except UnicodeDecodeError:
        raise VisposeError(f"{what} is not UTF-8 text (binary or corrupt)", path=p) from None
    except OSError as exc:
        raise VisposeError(f"cannot read {what}: {exc.strerror}", path=p) from None


def load_json(path: str | os.PathLike[str], what: str = "JSON file") -> Any:
    """Parse a JSON file; malformed JSON is a :class:`VisposeError` naming the line."""
    text = read_text(path, what)
    try:
        return json.loads(text)
    except json.JSONDecodeError as exc:
        raise VisposeError(f"malformed JSON: {exc.msg}", path=path, line=exc.lineno) from None
    except RecursionError:
        raise VisposeError("JSON nested too deeply", path=path) from None


def load_yaml(path: str | os.PathLike[str], what: str = "YAML file") -> Any:
    """Parse a YAML file with the safe loader; malformed YAML names the line."""
    text = read_text(path, what)
    try:
        return yaml.safe_load(text)
    except yaml.MarkedYAMLError as exc:
        line = exc.problem_mark.line + 1 if exc.problem_mark is not None else None
        raise VisposeError(f"malformed YAML: {exc.problem}", path=path, line=line) from None
    except (yaml.YAMLError, RecursionError, ValueError) as exc:
        raise VisposeError(f"malformed YAML: {exc}", path=path) from None


def resolve_inside(
    root: str | os.PathLike[str], relative: str, *, allow_outside: bool = False, what: str = "path"
) -> Path:
    """Resolve ``relative`` (a path written inside a project or annotation file) against ``root``.

    Absolute paths and paths that climb out of ``root`` (``..``) are refused unless
    ``allow_outside`` (the CLIs' ``--allow-outside``): a dataset file cannot make a tool read or
    write elsewhere on the machine.
    """
    if not isinstance(relative, str) or relative == "" or "\x00" in relative:
        raise VisposeError(f"{what} must be a non-empty string without NUL characters, got {relative!r}")
    base = Path(root).resolve()
    p = Path(relative)
    target = (p if p.is_absolute() else base / p).resolve()
    if not allow_outside and base != target and base not in target.parents:
        raise VisposeError(
            f"{what} {relative!r} points outside its dataset root {base}",
            hint="keep files below the root, or pass --allow-outside if you trust this file",
        )
    return target
