"""Small boundary helpers: atomic writes and safe text reading (the temporaries they write
through: :mod:`vispose.temp_files`)."""

from __future__ import annotations

import contextlib
import json
import os
import re
import stat
from collections.abc import Iterator
from pathlib import Path
from typing import IO, Any

import numpy as np
import yaml

from vispose.errors import VisposeError
from vispose.temp_files import check_name_length, fsync_dir, hidden_stem, make_temp_file


@contextlib.contextmanager
def atomic_write(path: str | os.PathLike[str], mode: str = "w", encoding: str | None = "utf-8") -> Iterator[IO[Any]]:
    """Write ``path`` through a temporary file in the same folder, renamed over it on success.

    On any failure the temporary file is removed and the old ``path`` stays as it was.
    """
    target = Path(path)
    target.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = make_temp_file(target)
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
        fsync_dir(target.parent)  # make the rename durable
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise


class OutputLock:
    """An exclusive hold on one output while a command writes it, so that a second command
    writing the same output at the same time stops at once with one line instead of racing
    it (for a shared commit journal, say). The lock is ``flock`` on a hidden ``.NAME.lock``
    beside the output: the OS releases it when the process dies, so a kill leaves no stale
    lock; the file is removed on :meth:`release`. Creating it also shows, before any work is
    done, that the output's folder is writable."""

    def __init__(self, target: str | os.PathLike[str], what: str = "output") -> None:
        self.target = Path(target)
        self.path = self.target.with_name(f".{hidden_stem(self.target.name)}.lock")
        self.what = what
        self._fd: int | None = None

    def acquire(self) -> OutputLock:
        import fcntl

        check_name_length(self.target, self.what)  # before any work, not when writing it
        while True:
            try:
                self.target.parent.mkdir(parents=True, exist_ok=True)
                fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
            except OSError as exc:
                raise VisposeError(
                    f"cannot write the {self.what} here: {exc.strerror}",
                    path=self.target.parent,
                    hint="choose a folder you can write to",
                ) from None
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except OSError:
                os.close(fd)
                raise VisposeError(
                    f"another process is writing this {self.what} right now",
                    path=self.target,
                    hint="wait for it to finish, or write to another path",
                ) from None
            try:  # the file may have been removed by the previous holder before we locked it
                same = os.stat(self.path).st_ino == os.fstat(fd).st_ino
            except FileNotFoundError:
                same = False
            if same:
                self._fd = fd
                return self
            os.close(fd)

    def release(self) -> None:
        if self._fd is not None:
            with contextlib.suppress(OSError):
                os.unlink(self.path)
            os.close(self._fd)
            self._fd = None

    def __enter__(self) -> OutputLock:
        return self.acquire()

    def __exit__(self, *exc: object) -> None:
        self.release()


def save_json(path: str | os.PathLike[str], data: Any, *, indent: int | None = 1) -> None:
    """Atomically write ``data`` as JSON (keys in insertion order, deterministic)."""
    with atomic_write(path) as f:
        json.dump(data, f, indent=indent, allow_nan=False)
        f.write("\n")


def save_bytes(path: str | os.PathLike[str], data: bytes) -> None:
    """Atomically write bytes."""
    with atomic_write(path, "wb", encoding=None) as f:
        f.write(data)


#: Largest file each kind of reader takes (bytes): a file over it is refused before it is read,
#: so that ``/dev/zero`` or a mistaken multi-GB file cannot exhaust memory. Kinds not named here
#: get :data:`DEFAULT_READ_LIMIT`. The table is in docs/reliability.md.
READ_LIMITS: dict[str, int] = {
    **dict.fromkeys(
        (
            "calibration file",
            "cameras file",
            "camera poses file",
            "tags file",
            "tag map",
            "object map",
            "models file",
            "training config",
            "TagSLAM config",
            "run summary",
            "synthetic sequence manifest",
            "ROI file",
        ),
        16 << 20,
    ),
    **dict.fromkeys(("pose file", "TUM trajectory", "tag corners file", "quality file", "visibility file"), 256 << 20),
    **dict.fromkeys(
        ("COCO annotation file", "COCO file", "predictions file", "project file", "detection cache"), 1 << 30
    ),
}
DEFAULT_READ_LIMIT = 256 << 20


def _size_text(n: int) -> str:
    return f"{n / (1 << 20):.0f} MB" if n >= 1 << 20 else f"{n} bytes"


def read_bytes(path: str | os.PathLike[str], what: str = "file", *, limit: int | None = None) -> bytes:
    """The bytes of a regular file, refusing folders, FIFOs, devices and sockets (which could
    block forever or never end) and files over ``limit`` (default: :data:`READ_LIMITS` of
    ``what``), each in one line naming the file."""
    p = Path(path)
    cap = READ_LIMITS.get(what, DEFAULT_READ_LIMIT) if limit is None else limit
    try:
        st = p.stat()
    except FileNotFoundError:
        raise VisposeError(f"{what} not found", path=p, hint="check the path") from None
    except OSError as exc:
        raise VisposeError(f"cannot read {what}: {exc.strerror}", path=p) from None
    if stat.S_ISDIR(st.st_mode):
        raise VisposeError(f"expected a {what}, found a folder", path=p)
    if not stat.S_ISREG(st.st_mode):
        raise VisposeError(f"expected a {what}, found a {_file_kind(st.st_mode)}", path=p, hint="give a regular file")
    if st.st_size > cap:
        raise VisposeError(
            f"{what} is {_size_text(st.st_size)}, more than the limit of {_size_text(cap)}",
            path=p,
            hint="is this the right file?",
        )
    try:
        fd = os.open(p, os.O_RDONLY | getattr(os, "O_NONBLOCK", 0))
        with os.fdopen(fd, "rb") as f:
            if not stat.S_ISREG(os.fstat(f.fileno()).st_mode):  # swapped after the stat
                raise VisposeError(f"expected a {what}, found a special file", path=p, hint="give a regular file")
            data = f.read(cap + 1)
    except OSError as exc:
        raise VisposeError(f"cannot read {what}: {exc.strerror}", path=p) from None
    if len(data) > cap:
        raise VisposeError(
            f"{what} is more than the limit of {_size_text(cap)}", path=p, hint="is this the right file?"
        )
    return data


def _file_kind(mode: int) -> str:
    if stat.S_ISFIFO(mode):
        return "FIFO (named pipe)"
    if stat.S_ISCHR(mode) or stat.S_ISBLK(mode):
        return "device"
    if stat.S_ISSOCK(mode):
        return "socket"
    return "special file"


def not_a_file_error(
    path: str | os.PathLike[str], what: str, hint: str = "check the path", *, folder: bool = False
) -> VisposeError:
    """The error for ``what``, expected at ``path`` as a regular file (``folder``: a folder),
    that is missing or something else: "WHAT not found", "WHAT is a folder, not a file",
    "WHAT is a FIFO (named pipe), not a regular file" (a FIFO or a device is never "missing")."""
    p = Path(path)
    try:
        st = p.stat()
    except FileNotFoundError:
        return VisposeError(f"{what} not found", path=p, hint=hint)
    except OSError as exc:
        return VisposeError(f"cannot read {what}: {exc.strerror}", path=p, hint=hint)
    if stat.S_ISDIR(st.st_mode):
        return VisposeError(f"{what} is a folder, not a file", path=p, hint=hint)
    if stat.S_ISREG(st.st_mode):
        return VisposeError(f"{what} is a file, not a folder", path=p, hint=hint)
    expected = "a folder" if folder else "a regular file"
    return VisposeError(f"{what} is a {_file_kind(st.st_mode)}, not {expected}", path=p, hint=hint)


def read_text(path: str | os.PathLike[str], what: str = "file", *, limit: int | None = None) -> str:
    """Read a UTF-8 text file (:func:`read_bytes`: a regular file under its kind's size limit),
    with a clear error when missing or not text."""
    data = read_bytes(path, what, limit=limit)
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError:
        raise VisposeError(f"{what} is not UTF-8 text (binary or corrupt)", path=path) from None


def load_json(path: str | os.PathLike[str], what: str = "JSON file") -> Any:
    """Parse a JSON file; malformed JSON is a :class:`VisposeError` naming the line."""
    text = read_text(path, what)
    try:
        return json.loads(text)
    except json.JSONDecodeError as exc:
        raise VisposeError(f"malformed JSON: {exc.msg}", path=path, line=exc.lineno) from None
    except RecursionError:
        raise VisposeError("JSON nested too deeply", path=path) from None
    except ValueError as exc:  # an integer of more than 4300 digits (int() refuses to convert it)
        raise VisposeError(f"malformed JSON: {str(exc).split(';')[0]}", path=path) from None


class _UniqueKeySafeLoader(yaml.SafeLoader):
    """The safe loader, refusing a key written twice in one mapping (plain YAML keeps the last
    one silently, so a duplicated camera, tag or model entry would be lost without a word), and
    refusing aliases (``*name``) before anything is composed: our writers never emit them, and a
    few hundred bytes of nested aliases (an "alias bomb") expand to gigabytes."""

    def compose_node(self, parent: yaml.Node | None, index: Any) -> yaml.Node | None:
        if self.check_event(yaml.events.AliasEvent):
            event = self.peek_event()
            raise yaml.composer.ComposerError(
                None, None, f"YAML aliases are not accepted (*{event.anchor}); write the value out", event.start_mark
            )
        return super().compose_node(parent, index)  # type: ignore[no-any-return]


def _unique_mapping(loader: yaml.SafeLoader, node: yaml.MappingNode, deep: bool = False) -> Any:
    first_line: dict[Any, int] = {}
    for key_node, _ in node.value:
        if key_node.tag == "tag:yaml.org,2002:merge":  # `<<: *base` entries may be overridden
            continue
        key = loader.construct_object(key_node, deep=True)
        try:
            seen = first_line.get(key)
        except TypeError:  # an unhashable key: the base constructor reports it
            continue
        if seen is not None:
            raise yaml.constructor.ConstructorError(
                None, None, f"duplicate key {key!r} (first given on line {seen})", key_node.start_mark
            )
        first_line[key] = key_node.start_mark.line + 1
    return yaml.SafeLoader.construct_mapping(loader, node, deep)


_UniqueKeySafeLoader.add_constructor(yaml.resolver.BaseResolver.DEFAULT_MAPPING_TAG, _unique_mapping)
# YAML 1.2 floats that PyYAML's 1.1 rules read as text: an exponent without a dot or without a
# sign (``1e-4``, ``5e1``, ``1.0e12``), as C++ and ROS 2 readers (yaml-cpp) and hand-written
# TagSLAM / Kalibr files write them
_UniqueKeySafeLoader.add_implicit_resolver(
    "tag:yaml.org,2002:float",
    re.compile(r"^[-+]?[0-9][0-9_]*(?:\.[0-9_]*)?[eE][-+]?[0-9]+$"),
    list("-+0123456789"),
)


def parse_yaml(text: str, *, lines: dict[str, int] | None = None) -> Any:
    """``yaml.safe_load(text)`` that also refuses duplicated keys; raises ``yaml.YAMLError``.

    With ``lines``, fills it with the 1-based line of every key and list item, by dotted key
    path (``bodies[0].lab.tags[1].id``, the paths :class:`vispose.keyed.Keyed` names).
    """
    loader = _UniqueKeySafeLoader(text)
    try:
        node = loader.get_single_node()
        if node is None:
            return None
        data = loader.construct_document(node)
        if lines is not None:
            _record_lines(loader, node, "", lines, set())
        return data
    finally:
        loader.dispose()


def _record_lines(loader: yaml.SafeLoader, node: yaml.Node, prefix: str, out: dict[str, int], seen: set[int]) -> None:
    """Walk a composed (and constructed: merge keys already flattened) node tree. Each node is
    visited once, so aliases (and alias bombs) cost nothing; their paths fall back to a parent's line."""
    if id(node) in seen:
        return
    seen.add(id(node))
    if isinstance(node, yaml.MappingNode):
        for key_node, value_node in node.value:
            if not isinstance(key_node, yaml.ScalarNode):
                continue
            try:
                name = str(loader.construct_object(key_node, deep=True))
            except yaml.YAMLError:
                continue
            key = f"{prefix}.{name}" if prefix else name
            out[key] = key_node.start_mark.line + 1
            _record_lines(loader, value_node, key, out, seen)
    elif isinstance(node, yaml.SequenceNode):
        for i, item in enumerate(node.value):
            key = f"{prefix}[{i}]"
            out[key] = item.start_mark.line + 1
            _record_lines(loader, item, key, out, seen)


def yaml_from_text(text: str, path: str | os.PathLike[str] | None, *, lines: dict[str, int] | None = None) -> Any:
    """:func:`parse_yaml` of text read from ``path``: malformed YAML (or a key given twice in one
    mapping) is a :class:`VisposeError` naming the line."""
    try:
        return parse_yaml(text, lines=lines)
    except yaml.MarkedYAMLError as exc:
        line = exc.problem_mark.line + 1 if exc.problem_mark is not None else None
        raise VisposeError(f"malformed YAML: {exc.problem}", path=path, line=line) from None
    except (yaml.YAMLError, RecursionError, ValueError) as exc:
        raise VisposeError(f"malformed YAML: {exc}", path=path) from None


def _plain(data: Any) -> Any:
    """``data`` with numpy scalars and arrays, tuples and paths as plain YAML types."""
    if isinstance(data, dict):
        return {_plain(k): _plain(v) for k, v in data.items()}
    if isinstance(data, list | tuple):
        return [_plain(v) for v in data]
    if isinstance(data, np.ndarray):
        return _plain(data.tolist())
    if isinstance(data, np.generic):
        return data.item()
    if isinstance(data, os.PathLike):
        return os.fspath(data)
    return data


def dump_yaml(data: Any, *, header: str = "", flow: bool | None = False) -> str:
    """YAML text of ``data`` (keys in insertion order; numpy values as plain numbers), after
    ``header`` (comment lines, written as given). ``flow=None`` writes short lists inline."""
    return header + yaml.safe_dump(_plain(data), sort_keys=False, default_flow_style=flow, allow_unicode=True)


def save_yaml(path: str | os.PathLike[str], data: Any, *, header: str = "", flow: bool | None = False) -> None:
    """Atomically write ``data`` as YAML (:func:`dump_yaml`); the pair of :func:`vispose.keyed.load_yaml`."""
    text = dump_yaml(data, header=header, flow=flow)
    with atomic_write(path) as f:
        f.write(text)


#: The mesh formats a model may be given in (``vispose.models.load_mesh`` reads them).
MESH_SUFFIXES = (".obj", ".ply", ".stl", ".glb", ".gltf", ".off")


def is_mesh_path(model: str) -> bool:
    """Whether a project's or object map's ``model`` text names a mesh file rather than a
    registry entry: a mesh suffix, an absolute path, or a path with a folder in it."""
    p = Path(model)
    return p.suffix.lower() in MESH_SUFFIXES or p.is_absolute() or len(p.parts) > 1


def model_path_text(model: str, base_dir: str | os.PathLike[str] | None, *, to_file: bool) -> str:
    """A model's text between its file form (a mesh path relative to ``base_dir``, the folder of
    the file it is written in) and its in-memory form (an absolute, normalised path).

    Registry names pass unchanged, as does everything when ``base_dir`` is None. ``to_file``:
    absolute -> relative (a path on another drive stays absolute); else relative -> absolute.
    """
    if base_dir is None or not is_mesh_path(model):
        return model
    base = Path(base_dir).absolute()
    if to_file:
        try:
            return Path(os.path.relpath(Path(model).absolute(), base)).as_posix()
        except ValueError:  # another drive (Windows)
            return Path(model).as_posix()
    p = Path(model)
    return Path(os.path.normpath(p if p.is_absolute() else base / p)).as_posix()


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


def read_csv_table(
    path: str | os.PathLike[str], what: str, required: tuple[str, ...] = ()
) -> tuple[list[str], list[tuple[int, dict[str, str]]]]:
    """Read a CSV file with a header: ``(columns, [(line number, {column: stripped text})])``.

    A missing required column, a row with more cells than the header, or a malformed CSV is a
    :class:`VisposeError` naming the line.
    """
    import csv
    import io

    text = read_text(path, what)
    reader = csv.reader(io.StringIO(text))
    try:
        header = next(reader, None)
        if header is None:
            raise VisposeError(f"{what} is empty", path=path, hint="expected a header line")
        columns = [c.strip() for c in header]
        missing = [c for c in required if c not in columns]
        if missing:
            raise VisposeError(
                f"{what} lacks the column(s) {', '.join(missing)}", path=path, line=1, hint="check the header line"
            )
        rows: list[tuple[int, dict[str, str]]] = []
        for cells in reader:
            lineno = reader.line_num
            if not cells or all(c.strip() == "" for c in cells):
                continue
            if len(cells) > len(columns):
                raise VisposeError(
                    f"row has {len(cells)} cells but the header has {len(columns)}", path=path, line=lineno
                )
            row = {col: (cells[i].strip() if i < len(cells) else "") for i, col in enumerate(columns)}
            rows.append((lineno, row))
    except csv.Error as exc:
        raise VisposeError(f"malformed CSV: {exc}", path=path, line=reader.line_num) from None
    return columns, rows
