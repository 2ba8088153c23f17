"""Table of every text loader with a valid seed file, shared by the fuzz test and bench/fuzz.py.

Each entry: name -> (file name to write, valid seed text, loader(path)). A loader may succeed or
raise VisposeError on any input; anything else escaping is a bug.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

from hypothesis import strategies as st


def _pose_csv(p: Path) -> Any:
    from vispose.poses import load_pose_csv

    return load_pose_csv(p)


def _registry(p: Path) -> Any:
    from vispose.models import load_registry

    reg = load_registry(p)
    for name in reg.names():  # also exercise the per-model loading path
        info = reg.get(name)
        _ = (info.units, info.symmetry, info.diameter)
    return reg


LOADERS: dict[str, tuple[str, str, Callable[[Path], Any]]] = {
    "pose_csv": (
        "poses.csv",
        "image,x,y,z,qw,qx,qy,qz\n000000.png,0.1,0.2,0.3,1,0,0,0\n000001.png,0.1,0.2,0.35,0.9,0.1,0,0\n",
        _pose_csv,
    ),
    "models_yaml": (
        "models.yaml",
        "models:\n  h: {file: h.ply, units: mm, diameter: 0.2, symmetry: {discrete: [{axis: [0, 1, 0], angle_deg: 180}], continuous: [[0, 1, 0]]}}\n",
        _registry,
    ),
    "models_txt": ("models.txt", "umichhandle /nowhere/UMich_THandle.obj\nsoihandle soi.obj\n", _registry),
}


def register(name: str, filename: str, seed: str, loader: Callable[[Path], Any]) -> None:
    """Add a loader to the table (used by area modules that own a format)."""
    LOADERS[name] = (filename, seed, loader)


@st.composite
def mutated(draw: st.DrawFn, seed: str) -> bytes:
    """Realistic corruptions of a valid file: truncation, edits, garbage, encodings."""
    kind = draw(st.sampled_from(["edit", "truncate", "text", "binary", "numbers"]))
    raw = seed.encode()
    if kind == "truncate":
        return raw[: draw(st.integers(0, len(raw)))]
    if kind == "text":
        return draw(st.text(max_size=200)).encode("utf-8", "surrogatepass")
    if kind == "binary":
        return draw(st.binary(max_size=200))
    if kind == "numbers":
        repl = draw(st.sampled_from(["nan", "inf", "-1", "0", "1e308", "-0", "[]", "{}", "null", "''", "x"]))
        tokens = seed.replace(",", " , ").split(" ")
        idx = draw(st.integers(0, max(0, len(tokens) - 1)))
        tokens[idx] = repl
        return " ".join(tokens).replace(" , ", ",").encode()
    data = bytearray(raw)
    for _ in range(draw(st.integers(1, 6))):
        pos = draw(st.integers(0, len(data)))
        op = draw(st.sampled_from(["insert", "delete", "replace"]))
        chunk = (
            draw(st.binary(min_size=1, max_size=4))
            if draw(st.booleans())
            else draw(st.sampled_from([b":", b",", b"\n", b"[", b"{", b"-", b"#", b"\t", b" ", b"'", b'"', b"0"]))
        )
        if op == "insert":
            data[pos:pos] = chunk
        elif op == "delete":
            del data[pos : pos + len(chunk)]
        else:
            data[pos : pos + len(chunk)] = chunk
    return bytes(data)
