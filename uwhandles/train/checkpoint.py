"""Checkpoints: plain dicts of tensors, numbers and strings, saved atomically and read with
``torch.load(weights_only=True)`` (no pickle of arbitrary objects). A corrupt, truncated or
foreign file is a :class:`VisposeError`."""

from __future__ import annotations

import io
import zipfile
from pathlib import Path
from typing import Any

import torch

from vispose.errors import VisposeError
from vispose.io_utils import save_bytes

FORMAT = "uwhandles-silhonet-fisheye/1"


def save_checkpoint(path: str | Path, payload: dict[str, Any]) -> None:
    """Write ``payload`` (with the format tag) atomically."""
    buf = io.BytesIO()
    torch.save({"format": FORMAT, **payload}, buf)
    save_bytes(path, buf.getvalue())


def read_torch_file(path: str | Path, what: str) -> Any:
    """``torch.load(path, weights_only=True)`` on the CPU, every failure a :class:`VisposeError`."""
    p = Path(path)
    if not p.is_file():
        raise VisposeError(f"{what} not found", path=p, hint="check the path")
    try:
        return torch.load(p, map_location="cpu", weights_only=True)
    except (
        RuntimeError,
        EOFError,
        OSError,
        ValueError,
        KeyError,
        AttributeError,
        zipfile.BadZipFile,
        ImportError,
    ) as exc:
        text = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise VisposeError(
            f"{what} is corrupt or not a torch file ({text[:160]})",
            path=p,
            hint="re-create it; weights_only=True refuses arbitrary pickles",
        ) from None
    except Exception as exc:  # pickle.UnpicklingError and friends
        raise VisposeError(f"{what} is corrupt or not a torch file ({type(exc).__name__})", path=p) from None


def load_checkpoint(path: str | Path) -> dict[str, Any]:
    """A training checkpoint written by :func:`save_checkpoint` (validated format)."""
    data = read_torch_file(path, "checkpoint")
    if not isinstance(data, dict) or data.get("format") != FORMAT:
        raise VisposeError(
            "not a uwhandles training checkpoint",
            path=path,
            key="format",
            hint="give RUNDIR/best.pt or RUNDIR/last.pt written by 'uwhandles train'",
        )
    for key in ("config", "categories", "model", "step"):
        if key not in data:
            raise VisposeError(
                f"checkpoint lacks {key!r}", path=path, key=key, hint="the file is truncated or from another tool"
            )
    return data


__all__ = ["FORMAT", "load_checkpoint", "read_torch_file", "save_checkpoint"]
