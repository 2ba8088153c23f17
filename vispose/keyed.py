"""One keyed reader: a typed view over a loaded YAML or JSON document.

Every loader of a keyed file (projects, tag configs, model registries, calibrations, COCO files,
predictions) reads its values through :class:`Keyed`, so that every error has one form::

    FILE:LINE: KEY: problem (fix)

``FILE`` is the document's path, ``LINE`` the YAML line of the key (absent for JSON), ``KEY``
the dotted key path (``bodies[0].lab.tags[1].id``). The errors are
:class:`~vispose.errors.VisposeError`, which the command line prints as that one line with exit
status 2. The type problems read ``expected WHAT, got VALUE``.

The reader is strict: where a number is expected a boolean is refused (YAML ``true`` is an
``int`` in Python), so is NaN or infinity, and a string is refused unless the call allows it
(``strings=True``, for ids written as mapping keys), and then only plain decimal digits
(``1_000``, `` 5``, ``nan`` or ``0x10`` are refused even though Python's ``float()`` takes them).

Example::

    doc = load_yaml(path, "tags file")
    doc.only({"default_tag_size", "anchor"})
    size = doc["default_tag_size"].float(positive=True)
    anchor = doc["anchor"].optional()
    world_T_tag = anchor["pose"].pose7(default=np.eye(4)) if anchor else np.eye(4)
"""

from __future__ import annotations

import builtins
import math
import os
import re
from collections.abc import Callable, Collection, Iterator, Sequence
from typing import Any, TypeVar

import numpy as np

from vispose import io_utils
from vispose.errors import VisposeError
from vispose.typing import F64

T = TypeVar("T")

#: Default of a typed getter: the value must be there.
REQUIRED: Any = type("Required", (), {"__repr__": lambda self: "REQUIRED"})()

_INT_TEXT = re.compile(r"[+-]?[0-9]+\Z")
#: a plain decimal number as text (no "_", no spaces, no nan/inf, no hex)
FLOAT_TEXT = re.compile(r"[+-]?([0-9]+(\.[0-9]*)?|\.[0-9]+)([eE][+-]?[0-9]+)?\Z")
POSE7_HINT = "write x, y, z, qw, qx, qy, qz: 7 finite numbers, the quaternion of unit length"


def bound_text(x: float) -> str:
    """A bound as a range error states it: an integer in full (``2147483647``), else ``%g``."""
    return str(x) if isinstance(x, int) else f"{x:g}"


def describe(value: Any) -> str:
    """A value as an error message shows it: ``'big'``, ``true (a boolean)``, ``a mapping``."""
    if isinstance(value, bool):
        return f"{'true' if value else 'false'} (a boolean)"
    if value is None:
        return "null"
    if isinstance(value, str):
        return repr(value if len(value) <= 40 else value[:37] + "...")
    if isinstance(value, int | float):
        return repr(value)
    if isinstance(value, dict):
        return "a mapping"
    if isinstance(value, list | tuple):
        return f"a list of {len(value)}"
    return f"a {type(value).__name__}"


class _Doc:
    """What the views of one document share: its path, key lines and the missing-key hint."""

    __slots__ = ("lines", "missing_hint", "path")

    def __init__(self, path: str | None, lines: dict[str, int] | None, missing_hint: str | None) -> None:
        self.path = path
        self.lines = lines or {}
        self.missing_hint = missing_hint


class Keyed:
    """A value of a document at a dotted key path, with typed, checked access.

    ``Keyed(data, path=...)`` views data already parsed; :func:`load_yaml`, :func:`load_json`
    and :func:`parse_yaml` read a file (YAML keeps its line numbers). ``view[key]`` (or
    ``view[index]``) is the child view, which may be absent (``present`` False): a typed getter
    on it returns its ``default`` or raises ``missing key``. A ``null`` value counts as absent
    where a ``default`` is given.
    """

    __slots__ = ("_doc", "_lkey", "_parent", "key", "name", "present", "value")

    def __init__(
        self,
        value: Any,
        path: str | os.PathLike[str] | None = None,
        key: str = "",
        *,
        lines: dict[str, int] | None = None,
        missing_hint: str | None = None,
    ) -> None:
        self._doc = _Doc(None if path is None else str(path), lines, missing_hint)
        self._parent: Keyed | None = None
        self.value = value
        self.key = key
        self._lkey = key  # the path in the document (``key`` may be renamed: :meth:`renamed`)
        self.name: Any = None
        self.present = True

    # -- identity and errors --------------------------------------------------------------------

    @property
    def path(self) -> str | None:
        """The document's file (``None`` for data without one)."""
        return self._doc.path

    @property
    def line(self) -> int | None:
        """1-based YAML line of this key (of the nearest parent that has one: an absent key
        points at its mapping); ``None`` for JSON."""
        node: Keyed | None = self
        while node is not None:
            line = self._doc.lines.get(node._lkey)
            if line is not None:
                return line
            node = node._parent
        return None

    def fail(self, problem: str, hint: str | None = None) -> VisposeError:
        """The error ``FILE:LINE: KEY: problem (hint)`` for this value (to ``raise``)."""
        return VisposeError(problem, path=self._doc.path, line=self.line, key=self.key or None, hint=hint)

    def __repr__(self) -> str:
        where = f"{self.path}: " if self.path else ""
        return f"Keyed({where}{self.key or '(top)'} = {describe(self.value) if self.present else 'absent'})"

    # -- navigation -----------------------------------------------------------------------------

    def _child(self, name: Any, key: str, value: Any, present: bool) -> Keyed:
        child = Keyed.__new__(Keyed)
        child._doc = self._doc
        child._parent = self
        child.value = value
        child.key = key
        child._lkey = key if self._lkey is self.key else self._path_of(self._lkey, name)
        child.name = name
        child.present = present
        return child

    def _path_of(self, prefix: str, name: Any) -> str:
        if isinstance(name, int) and not isinstance(name, bool) and isinstance(self.value, list):
            return f"{prefix}[{name}]"
        return f"{prefix}.{name}" if prefix else str(name)

    def _child_key(self, name: Any) -> str:
        return self._path_of(self.key, name)

    def renamed(self, key: str) -> Keyed:
        """This value named ``key`` in errors (e.g. TagSLAM's ``bodies.lab`` for ``bodies[0].lab``);
        the lines stay those of the file."""
        view = self._child(self.name, key, self.value, self.present)
        view._parent, view._lkey = self._parent, self._lkey
        return view

    def __getitem__(self, name: Any) -> Keyed:
        """The child at a mapping key or a list index (absent when not there, or when this
        view is absent itself)."""
        if not self.present:
            return self._child(name, self._child_key(name), None, False)
        if isinstance(self.value, list) and isinstance(name, int) and not isinstance(name, bool):
            ok = -len(self.value) <= name < len(self.value)
            return self._child(name, self._child_key(name), self.value[name] if ok else None, ok)
        if not isinstance(self.value, dict):
            raise self.fail(f"expected a mapping, got {self._got()}")
        try:
            present = name in self.value
        except TypeError:  # an unhashable name
            present = False
        return self._child(name, self._child_key(name), self.value.get(name) if present else None, present)

    def __contains__(self, name: Any) -> bool:
        """Whether a mapping has ``name`` with a value other than ``null``."""
        return isinstance(self.value, dict) and self.value.get(name) is not None

    @property
    def is_map(self) -> bool:
        return self.present and isinstance(self.value, dict)

    @property
    def is_list(self) -> bool:
        return self.present and isinstance(self.value, list)

    def optional(self) -> Keyed | None:
        """This view, or ``None`` when the key is absent or ``null``."""
        return self if self.present and self.value is not None else None

    def name_view(self) -> Keyed:
        """A view of this entry's mapping key (to check a key that is an id: ``tag_sizes: {10: ...}``)."""
        view = self._child(self.name, self.key, self.name, True)
        view._parent, view._lkey = self._parent, self._lkey
        return view

    def only(self, allowed: Collection[str], hint: str | None = None) -> Keyed:
        """Refuse a key of this mapping that is not in ``allowed``; returns ``self``."""
        self.expect_map()
        extra = sorted(str(k) for k in self.value if str(k) not in allowed)
        if extra:
            raise self[extra[0]].fail(
                f"unknown key {extra[0]!r}", hint or "allowed: " + ", ".join(sorted(map(str, allowed)))
            )
        return self

    # -- containers -----------------------------------------------------------------------------

    def _need(self, default: Any, hint: builtins.str | None = None) -> tuple[bool, Any]:
        """``(True, default)`` when absent/null with a default; raise ``missing key`` when absent
        (with ``hint``, else the document's hint for missing keys)."""
        if not self.present:
            if default is REQUIRED:
                raise self.fail("missing key", hint or self._doc.missing_hint)
            return True, default
        if self.value is None and default is not REQUIRED:
            return True, default
        return False, None

    def _got(self) -> str:
        return describe(self.value)

    def map(self, default: Any = REQUIRED, *, what: str = "a mapping") -> dict[Any, Keyed]:
        """The children of a mapping by key, in file order."""
        done, out = self._need(default)
        if done:
            return out if not out else {k: Keyed(v, self.path, self._child_key(k)) for k, v in out.items()}
        if not isinstance(self.value, dict):
            raise self.fail(f"expected {what}, got {self._got()}")
        return {k: self[k] for k in self.value}

    def expect_map(self, what: builtins.str = "a mapping") -> Keyed:
        """This view, checked to be a mapping (``missing key`` when absent)."""
        self._need(REQUIRED)
        if not isinstance(self.value, dict):
            raise self.fail(f"expected {what}, got {self._got()}")
        return self

    def items(self) -> Iterator[tuple[Any, Keyed]]:
        """``(key, child)`` of a mapping (absent or ``null``: none)."""
        yield from (self.map(default={}) or {}).items()

    def list(
        self, default: Any = REQUIRED, *, what: str = "a list", min_len: int = 0, max_len: int | None = None
    ) -> builtins.list[Keyed]:
        """The children of a list (``what`` names it in the error, e.g. ``list of objects``)."""
        done, out = self._need(default)
        if done:
            return out if not out else [Keyed(v, self.path, f"{self.key}[{i}]") for i, v in enumerate(out)]
        if not isinstance(self.value, list):
            raise self.fail(f"expected {what}, got {self._got()}")
        n = len(self.value)
        if n < min_len or (max_len is not None and n > max_len):
            want = f"{min_len}" if max_len == min_len else f"{min_len}..{max_len if max_len is not None else ''}"
            raise self.fail(f"expected {what} of {want} entries, got {n}")
        return [self[i] for i in range(n)]

    def __iter__(self) -> Iterator[Keyed]:
        """The children of a list (absent or ``null``: none)."""
        return iter(self.list(default=[]) or [])

    # -- scalars --------------------------------------------------------------------------------

    def str(
        self,
        default: Any = REQUIRED,
        *,
        choices: Collection[builtins.str] | None = None,
        nonempty: bool = False,
        what: builtins.str = "a string",
        hint: builtins.str | None = None,
    ) -> builtins.str:
        """A string (one of ``choices``, if given)."""
        done, out = self._need(default, hint)
        if done:
            return out  # type: ignore[no-any-return]
        v = self.value
        if not isinstance(v, str):
            raise self.fail(f"expected {what}, got {self._got()}", hint)
        if nonempty and not v.strip():
            raise self.fail(f"expected {what}, got an empty string", hint)
        if "\x00" in v:
            raise self.fail("text contains a NUL character", hint)
        if choices is not None and v not in choices:
            raise self.fail(f"expected one of {', '.join(choices)}, got {v!r}", hint)
        return v

    def bool(self, default: Any = REQUIRED, *, hint: builtins.str | None = None) -> builtins.bool:
        """``true`` or ``false`` (not 0/1, not ``"yes"``)."""
        done, out = self._need(default, hint)
        if done:
            return out  # type: ignore[no-any-return]
        if not isinstance(self.value, bool):
            raise self.fail(f"expected true or false, got {self._got()}", hint)
        return self.value

    def _number(
        self, what: builtins.str, strings: builtins.bool, integer: builtins.bool, hint: builtins.str | None
    ) -> Any:
        v = self.value
        if isinstance(v, str) and strings:
            text = v
            if not (_INT_TEXT if integer else FLOAT_TEXT).match(text):
                raise self.fail(
                    f"expected {what}, got {v!r}", hint or "write plain digits, without '_', spaces or words"
                )
            v = int(text) if integer else float(text)
        if isinstance(v, bool):
            raise self.fail(f"expected {what}, got {describe(v)}", hint)
        if integer:
            if not isinstance(v, int):
                raise self.fail(f"expected {what}, got {self._got()}", hint)
            return int(v)
        if not isinstance(v, int | float):
            raise self.fail(f"expected {what}, got {self._got()}", hint)
        x = float(v)
        if not math.isfinite(x):
            raise self.fail(f"expected a finite number, got {v!r}", hint)
        return x

    @staticmethod
    def _range_text(
        noun: builtins.str, lo: builtins.float | None, hi: builtins.float | None, positive: builtins.bool
    ) -> builtins.str:
        if positive and hi is None:
            return f"a positive {noun}"
        parts = (["> 0"] if positive else []) + ([f">= {bound_text(lo)}"] if lo is not None else [])
        parts += [f"<= {bound_text(hi)}"] if hi is not None else []
        article = "an" if noun[0] in "aeiou" else "a"
        return f"{article} {noun} " + " and ".join(parts)

    def float(
        self,
        default: Any = REQUIRED,
        *,
        positive: builtins.bool = False,
        min: builtins.float | None = None,
        max: builtins.float | None = None,
        strings: builtins.bool = False,
        what: builtins.str | None = None,
        hint: builtins.str | None = None,
    ) -> builtins.float:
        """A finite number (an ``int`` in the file is taken); ``positive`` means > 0,
        ``min``/``max`` are inclusive."""
        done, out = self._need(default, hint)
        if done:
            return out  # type: ignore[no-any-return]
        x = self._number(what or "a number", strings, False, hint)
        if (positive and x <= 0) or (min is not None and x < min) or (max is not None and x > max):
            want = what or self._range_text("number", min, max, positive)
            raise self.fail(f"expected {want}, got {self.value!r}", hint)
        return x  # type: ignore[no-any-return]

    def int(
        self,
        default: Any = REQUIRED,
        *,
        min: builtins.int | None = None,
        max: builtins.int | None = None,
        strings: builtins.bool = False,
        what: builtins.str | None = None,
        hint: builtins.str | None = None,
    ) -> builtins.int:
        """An integer (not a float such as ``1.0``, not a boolean); ``min``/``max`` inclusive."""
        done, out = self._need(default, hint)
        if done:
            return out  # type: ignore[no-any-return]
        i = self._number(what or "an integer", strings, True, hint)
        if (min is not None and i < min) or (max is not None and i > max):
            want = what or self._range_text("integer", min, max, False)
            raise self.fail(f"expected {want}, got {i}", hint)
        return i  # type: ignore[no-any-return]

    def floats(
        self,
        n: builtins.int | Sequence[builtins.int] | None = None,
        default: Any = REQUIRED,
        *,
        flatten: builtins.bool = False,
        what: builtins.str | None = None,
        hint: builtins.str | None = None,
    ) -> F64:
        """A list of finite numbers as a float64 array; ``n`` is the count (or the allowed
        counts); ``flatten`` also takes a list of lists (a matrix by rows)."""
        done, out = self._need(default, hint)
        if done:
            return out if out is None else np.asarray(out, dtype=np.float64)  # type: ignore[return-value]
        counts = None if n is None else ((n,) if isinstance(n, int) else tuple(n))
        v = self.value
        if not isinstance(v, list | tuple):
            raise self.fail(f"expected {what or 'a list of numbers'}, got {self._got()}", hint)
        items: builtins.list[Any] = builtins.list(v)
        if flatten and items and all(isinstance(row, list | tuple) for row in items):
            items = [x for row in items for x in row]
        if counts is not None and len(items) not in counts:
            raise self.fail(f"needs {' or '.join(map(builtins.str, counts))} values, got {len(items)}", hint)
        vals = []
        for i, x in enumerate(items):
            if isinstance(x, bool) or not isinstance(x, int | float):
                raise self.fail(f"expected numbers, got {describe(x)} at position {i}", hint)
            if not math.isfinite(x):
                raise self.fail(f"contains NaN or infinite values ({x!r} at position {i})", hint)
            vals.append(float(x))
        return np.array(vals, dtype=np.float64)

    # -- checked conversions --------------------------------------------------------------------

    def check(
        self, convert: Callable[..., T], *args: Any, what: builtins.str = "value", hint: builtins.str | None = None
    ) -> T:
        """``convert(*args)`` (default: ``convert(self.value)``), its ``VisposeError``,
        ``ValueError`` or ``TypeError`` becoming ``KEY: bad WHAT: problem`` for this key."""
        try:
            return convert(*(args or (self.value,)))
        except VisposeError as exc:
            raise self.fail(f"bad {what}: {exc.message}", exc.hint or hint) from None
        except (ValueError, TypeError) as exc:
            raise self.fail(f"bad {what}: {exc}", hint) from None

    def pose7(self, default: Any = REQUIRED, *, hint: builtins.str = POSE7_HINT) -> F64:
        """A pose row ``x, y, z, qw, qx, qy, qz`` (a unit quaternion) as a 4x4 transform."""
        from vispose.transforms import pose7_to_T

        done, out = self._need(default, hint)
        if done:
            return out  # type: ignore[no-any-return]
        v = self.value
        if not isinstance(v, list | tuple) or len(v) != 7:
            raise self.fail(f"bad pose: expected 7 numbers x, y, z, qw, qx, qy, qz, got {self._got()}", hint)
        for i, x in enumerate(v):
            if isinstance(x, bool) or not isinstance(x, int | float):
                raise self.fail(f"bad pose: expected numbers, got {describe(x)} at position {i}", hint)
            if not math.isfinite(x):
                raise self.fail(f"bad pose: NaN or infinite value at position {i}", hint)
        return self.check(pose7_to_T, np.array(v, dtype=np.float64), what="pose", hint=hint)


def load_yaml(path: str | os.PathLike[str], what: str = "YAML file", *, missing_hint: str | None = None) -> Keyed:
    """A YAML file (read safely, :func:`vispose.io_utils.read_text`) as a :class:`Keyed` view
    that knows every key's line; the one YAML file loader."""
    return parse_yaml(io_utils.read_text(path, what), path, missing_hint=missing_hint)


def parse_yaml(text: str, path: str | os.PathLike[str] | None = None, *, missing_hint: str | None = None) -> Keyed:
    """YAML text (already read from ``path``) as a :class:`Keyed` view; malformed YAML is a
    :class:`VisposeError` naming the line, as :func:`load_yaml`."""
    lines: dict[str, int] = {}
    data = io_utils.yaml_from_text(text, path, lines=lines)
    return Keyed(data, path, lines=lines, missing_hint=missing_hint)


def load_json(path: str | os.PathLike[str], what: str = "JSON file", *, missing_hint: str | None = None) -> Keyed:
    """A JSON file as a :class:`Keyed` view (errors name the key; JSON keeps no lines)."""
    return Keyed(io_utils.load_json(path, what), path, missing_hint=missing_hint)


__all__ = ["POSE7_HINT", "REQUIRED", "Keyed", "bound_text", "describe", "load_json", "load_yaml", "parse_yaml"]
