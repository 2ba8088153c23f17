"""Checkpoints: plain dicts of tensors, numbers and strings, saved atomically and read with
``torch.load(weights_only=True)`` (no pickle of arbitrary objects). A corrupt, truncated or
foreign file is a :class:`VisposeError`."""

from __future__ import annotations

import io
import math
import zipfile
from pathlib import Path
from typing import Any

import torch

from vispose.errors import VisposeError
from vispose.io_utils import not_a_file_error, save_bytes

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
        raise not_a_file_error(p, what)
    _check_inflated_size(p, what)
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


#: Largest checkpoint read (bytes, as stored and as loaded): a paper-size network with its Adam
#: state is about 1.5 GB.
MAX_CHECKPOINT_BYTES = 4 << 30


def _check_inflated_size(path: Path, what: str) -> None:
    """What the file will take in memory, before it is loaded: ``torch.save`` stores its
    tensors uncompressed, so an archive whose members inflate well beyond its own size (a 4.7 MB
    file holding 3.3 GB) is not a checkpoint of ours."""
    size = path.stat().st_size
    if size > MAX_CHECKPOINT_BYTES:
        raise VisposeError(f"{what} is {size >> 20} MB, more than {MAX_CHECKPOINT_BYTES >> 20} MB", path=path)
    if not zipfile.is_zipfile(path):
        return  # a legacy (non-zip) torch file takes about its own size
    try:
        with zipfile.ZipFile(path) as z:
            inflated = sum(i.file_size for i in z.infolist())
    except (zipfile.BadZipFile, OSError, ValueError):
        return  # torch.load reports it
    if inflated > max(2 * size, 1 << 20) or inflated > MAX_CHECKPOINT_BYTES:
        raise VisposeError(
            f"{what} of {size / 1e6:.1f} MB would inflate to {inflated / 1e6:.0f} MB in memory",
            path=path,
            hint="torch.save writes uncompressed files: this one was made by something else",
        )


#: The fields of a checkpoint and what each must be (``load_checkpoint`` checks them all).
_FIELDS: dict[str, tuple[type | tuple[type, ...], str]] = {
    "config": (dict, "a mapping (the training config)"),
    "categories": (dict, "a mapping (the category table)"),
    "model": (dict, "a state dict of tensors"),
    "step": (int, "a step number >= 0"),
    "best_val": ((int, float), "a number"),
    "optimizer": (dict, "an optimizer state dict"),
    "references": (torch.Tensor, "a tensor of reference views"),
    "distance_scale": ((int, float), "a positive number"),
    "stage2": (dict, "a state dict of tensors"),
    "optimizer2": (dict, "an optimizer state dict"),
}
_REQUIRED = ("config", "categories", "model", "step")


def _check_fields(data: dict[str, Any], path: str | Path) -> None:
    """Every known field of the right type, checked once here (a wrong one would fail deep
    inside the networks or the optimizer)."""
    for key, (kind, what) in _FIELDS.items():
        if key not in data:
            if key in _REQUIRED:
                raise VisposeError(
                    f"checkpoint lacks {key!r}", path=path, key=key, hint="the file is truncated or from another tool"
                )
            continue
        v = data[key]
        bad = isinstance(v, bool) or not isinstance(v, kind)
        if not bad and key == "step":
            bad = v < 0
        if not bad and key == "distance_scale":
            bad = not (math.isfinite(v) and v > 0)
        if not bad and key in ("model", "stage2"):
            bad = not all(isinstance(k, str) and isinstance(t, torch.Tensor) for k, t in v.items())
        if not bad and key in ("optimizer", "optimizer2"):
            bad = not (isinstance(v.get("state"), dict) and isinstance(v.get("param_groups"), list))
        if not bad and key == "references":
            bad = v.dim() < 3 or (v.is_floating_point() and not bool(torch.isfinite(v).all()))
        if bad:
            shown = type(v).__name__ if not isinstance(v, int | float | str) else repr(v)[:40]
            raise VisposeError(
                f"checkpoint field {key!r} must be {what}, got {shown}",
                path=path,
                key=key,
                hint="the file is damaged or from another tool",
            )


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
    _check_fields(data, path)
    from uwhandles.train.config import config_from_dict

    config_from_dict(data["config"], where=f"{path} (its config)")  # the bounds of every key
    return data


__all__ = ["FORMAT", "load_checkpoint", "read_torch_file", "save_checkpoint"]
