"""Opening a bag as it comes (``rosbags``, pure Python) and reading its messages with one clear
error for whatever is wrong in it.

* ROS1: a ``.bag`` file, or a ``.bag.bz2`` (as TagSLAM's test suite ships them). The bz2 stream
  is decompressed with its first bytes checked for the ROS1 magic (``#ROSBAG V2.0``) and its size
  capped (``max_bytes``, ``--max-bag-mb``): a few hundred bytes of bz2 can decompress to
  gigabytes. It goes to a :class:`tempfile.SpooledTemporaryFile`: in memory up to
  :data:`SPOOL_BYTES`, beyond that an *unnamed* temporary file (``O_TMPFILE``, created already
  unlinked), so a kill at any moment leaves nothing in ``$TMPDIR`` to sweep; rosbags reads it
  through a path-like object (its ``RPath`` protocol). Chunks compressed inside the bag are
  capped the same way.
* ROS2: a bag folder (``metadata.yaml`` with ``.db3`` or ``.mcap`` files).

Message definitions come from the bag itself (ROS1 connection headers, ROS2 bags that store
them); a ROS2 bag without them gets ROS2 Humble's types plus the AprilTag messages
:mod:`vispose.tagslam.bag_msgs` knows. Every failure inside rosbags (a damaged index or chunk, a
message shorter than its type) is one :class:`~vispose.errors.VisposeError` naming the message,
topic and cause (:func:`iter_messages`).
"""

from __future__ import annotations

import bz2
import contextlib
import tempfile
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import IO, Any

from vispose.errors import VisposeError

#: The first bytes of every ROS1 bag this reader takes (rosbag format 2.0).
ROS1_MAGIC = b"#ROSBAG V2.0\n"
#: Default cap on a bag's decompressed size (and on one compressed chunk inside it).
DEFAULT_MAX_BYTES = 1 << 30
#: A decompressed bag stays in memory up to this size, beyond it in an unnamed temporary file.
SPOOL_BYTES = 64 << 20
_BLOCK = 1 << 20


def _mb(n: int) -> str:
    return f"{n / (1 << 20):,.0f} MB"


def _too_large(path: Path, limit: int, what: str) -> VisposeError:
    return VisposeError(
        f"{what} decompresses to more than {_mb(limit)}",
        path=path,
        hint="a bz2 bomb, or a bag that large: raise --max-bag-mb if it is real",
    )


def decompress_bz2(path: Path, max_bytes: int = DEFAULT_MAX_BYTES) -> IO[bytes]:
    """The decompressed bytes of a ``.bag.bz2`` (a seekable file object at offset 0): the ROS1
    magic checked in the first bytes, at most ``max_bytes`` decompressed (see the module)."""
    spool: IO[bytes] = tempfile.SpooledTemporaryFile(max_size=SPOOL_BYTES)
    try:
        try:
            with bz2.open(path, "rb") as src:
                head = src.read(len(ROS1_MAGIC))
                if head != ROS1_MAGIC:
                    raise VisposeError(
                        f"not a ROS1 bag: it decompresses to {head[:16]!r}..., not {ROS1_MAGIC!r}",
                        path=path,
                        hint="give a ROS1 .bag or .bag.bz2, or a ROS2 bag folder",
                    )
                spool.write(head)
                total = len(head)
                while chunk := src.read(_BLOCK):
                    total += len(chunk)
                    if total > max_bytes:
                        raise _too_large(path, max_bytes, "the bag")
                    _write(spool, chunk, path)
        except (EOFError, ValueError) as exc:
            raise VisposeError(f"cannot decompress: {exc}", path=path, hint="is it a whole .bz2 file?") from None
        except OSError as exc:
            if getattr(exc, "filename", None) is None and exc.errno is None:  # bz2's "Invalid data stream"
                raise VisposeError(f"cannot decompress: {exc}", path=path, hint="is it a .bz2 file?") from None
            raise
        spool.seek(0)
        return spool
    except BaseException:
        spool.close()
        raise


def _write(spool: IO[bytes], chunk: bytes, path: Path) -> None:
    try:
        spool.write(chunk)
    except OSError as exc:
        raise VisposeError(
            f"cannot decompress into {tempfile.gettempdir()}: {exc.strerror or exc}",
            path=path,
            hint="free space there, or set TMPDIR to a folder with room",
        ) from None


class _MemoryBag:
    """What rosbags' ROS1 reader needs of a path (``exists``, ``suffix``, ``open``), over an
    already decompressed bag; ``open`` hands the one file object over (the reader closes it)."""

    suffix = ".bag"

    def __init__(self, name: str, data: IO[bytes]) -> None:
        self.name, self._data = name, data

    def exists(self) -> bool:
        return True

    def is_dir(self) -> bool:
        return False

    def open(self, *args: Any, **kwargs: Any) -> IO[bytes]:
        self._data.seek(0)
        return self._data

    def __str__(self) -> str:
        return self.name


def _capped(decompress: Callable[[bytes], bytes], kind: str, limit: int, path: Path) -> Callable[[bytes], bytes]:
    """A chunk decompressor that stops past ``limit`` bytes (bz2 and lz4 can both be told so)."""
    if kind == "bz2":

        def run(data: bytes) -> bytes:
            out = bz2.BZ2Decompressor().decompress(data, max_length=limit + 1)
            if len(out) > limit:
                raise _too_large(path, limit, "a chunk of the bag")
            return out

        return run
    if kind == "lz4":

        def run_lz4(data: bytes) -> bytes:
            import lz4.frame

            out = lz4.frame.LZ4FrameDecompressor().decompress(data, max_length=limit + 1)
            if len(out) > limit:
                raise _too_large(path, limit, "a chunk of the bag")
            return bytes(out)

        return run_lz4
    return decompress


def _cap_chunks(reader: Any, limit: int, path: Path) -> None:
    """Cap the decompression of every chunk of the ROS1 readers inside ``reader``."""
    from rosbags.rosbag1.reader import Reader as Reader1
    from rosbags.rosbag1.reader import decompressors

    kinds = {id(f): k for k, f in decompressors.items()}
    for sub in getattr(reader, "readers", ()):
        if isinstance(sub, Reader1):
            for pos, ch in list(sub.chunks.items()):
                kind = kinds.get(id(ch.decompressor), "none")
                sub.chunks[pos] = ch._replace(decompressor=_capped(ch.decompressor, kind, limit, path))


def _default_store() -> Any:
    from rosbags.typesys import Stores, get_typestore

    from vispose.tagslam.bag_msgs import extra_types

    store = get_typestore(Stores.ROS2_HUMBLE)
    store.register(extra_types())
    return store


def _source(p: Path, stack: contextlib.ExitStack, max_bytes: int) -> Any:
    if p.is_dir():
        if not (p / "metadata.yaml").is_file():
            raise VisposeError("a folder without metadata.yaml", path=p, hint="give a ROS2 bag folder or a ROS1 .bag")
        return p
    if not p.is_file():
        raise VisposeError("bag not found", path=p, hint="give the ROS1 .bag or .bag.bz2 file, or a ROS2 bag folder")
    if p.suffix == ".bz2":
        return _MemoryBag(str(p), stack.enter_context(decompress_bz2(p, max_bytes)))
    if p.suffix in (".db3", ".mcap"):
        raise VisposeError("a ROS2 storage file alone", path=p, hint="give the bag folder holding it and metadata.yaml")
    with p.open("rb") as f:
        head = f.read(len(ROS1_MAGIC))
    if head != ROS1_MAGIC:
        raise VisposeError(
            f"not a readable ROS1 bag: it starts with {head[:16]!r}, not {ROS1_MAGIC!r}",
            path=p,
            hint="give a ROS1 .bag or .bag.bz2, or a ROS2 bag folder",
        )
    return p if p.suffix == ".bag" else _MemoryBag(str(p), stack.enter_context(p.open("rb")))


@contextlib.contextmanager
def open_bag(path: str | Path, max_bytes: int = DEFAULT_MAX_BYTES) -> Iterator[Any]:
    """An open ``rosbags.highlevel.AnyReader`` over a ROS1 bag (``.bag``, ``.bag.bz2``) or a ROS2
    bag folder; its ``connections`` and ``deserialize`` are what :func:`iter_messages` uses."""
    from rosbags.highlevel import AnyReader

    p = Path(path)
    with contextlib.ExitStack() as stack:
        src = _source(p, stack, max_bytes)
        kind = "ROS2 bag" if p.is_dir() else "ROS1 bag"
        try:
            reader = AnyReader([src], default_typestore=_default_store())
            reader.open()
        except Exception as exc:  # rosbags: ReaderError, struct errors, KeyError ... of a damaged file
            raise VisposeError(
                f"not a readable {kind}: {_cause(exc)}", path=p, hint=f"give a {kind}; rosbag reindex a damaged one"
            ) from None
        stack.callback(reader.close)
        _cap_chunks(reader, max_bytes, p)
        yield reader


def _cause(exc: BaseException) -> str:
    text = " ".join(str(exc).split()) or "(no message)"
    return f"{type(exc).__name__}: {text[:200]}"


def raw_messages(reader: Any, connections: Sequence[Any], path: str | Path) -> Iterator[tuple[int, Any, bytes]]:
    """``(k, connection, raw bytes)`` of every message on ``connections`` in time order (``k``
    counts from 1); a damaged index or chunk is one error naming where it happened."""
    if not connections:
        return
    it = reader.messages(connections=list(connections))
    k = 0
    while True:
        try:
            conn, _, raw = next(it)
        except StopIteration:
            return
        except VisposeError:
            raise
        except Exception as exc:  # rosbags on a damaged chunk: ReaderError, AssertionError, KeyError ...
            raise VisposeError(
                f"damaged bag after message {k}: {_cause(exc)}", path=path, hint="rosbag reindex/fix it, or re-record"
            ) from None
        k += 1
        yield k, conn, raw


def decode(reader: Any, k: int, conn: Any, raw: bytes, path: str | Path) -> Any:
    """Message ``k`` decoded; what rosbags cannot decode (short, corrupt) is one error naming it."""
    try:
        return reader.deserialize(raw, conn.msgtype)
    except Exception as exc:  # rosbags' SerdeError, struct.error, IndexError, UnicodeDecodeError ...
        raise message_error(path, k, conn, exc) from None


def iter_messages(reader: Any, connections: Sequence[Any], path: str | Path) -> Iterator[tuple[int, Any, Any]]:
    """``(k, connection, message)`` of every message on ``connections`` in time order: a damaged
    chunk or a message rosbags cannot decode is one error naming the message, its topic and type,
    and the cause."""
    for k, conn, raw in raw_messages(reader, connections, path):
        yield k, conn, decode(reader, k, conn, raw, path)


def message_error(path: str | Path, k: int, conn: Any, exc: BaseException | str) -> VisposeError:
    """The one error for message ``k`` of the bag that cannot be used."""
    why = exc if isinstance(exc, str) else _cause(exc)
    return VisposeError(
        f"message {k} on {conn.topic} ({conn.msgtype}) cannot be read: {why}",
        path=path,
        hint="the bag is damaged or its messages are not what their type says",
    )


__all__ = [
    "DEFAULT_MAX_BYTES",
    "ROS1_MAGIC",
    "SPOOL_BYTES",
    "decode",
    "decompress_bz2",
    "iter_messages",
    "message_error",
    "open_bag",
    "raw_messages",
]
