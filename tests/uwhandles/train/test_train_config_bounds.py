"""The training config's sizes and counts are bounded (issue #25 §3): a value past its limit is one
line naming the file, the line, the key and the allowed range, before anything is trained."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from uwhandles.train.config import DEFAULTS_YAML, config_from_dict, load_config
from uwhandles.train.presets import load_configs
from vispose.errors import VisposeError

#: (section or None, key, the largest value allowed): past it, a run would run out of memory,
#: start hundreds of processes, or hand numpy a seed it refuses.
LIMITS = [
    (None, "downsample", 32),
    (None, "batch_size", 256),
    (None, "seed", 2**31 - 1),
    (None, "num_workers", 64),
    (None, "min_visib_fract", 1),
    ("model", "fuse_channels", 2048),
    ("model", "roi_size", 128),
    ("model", "silhouette_size", 512),
    ("model", "head_channels", 1024),
    ("model", "fc_width", 8192),
    ("model", "dropout", 1),
    ("model", "stage2_width", 512),
    ("references", "channels", 1024),
    ("stage2", "batch_size", 4096),
]


def _nested(section: str | None, key: str, value: object) -> dict[str, object]:
    return {key: value} if section is None else {section: {key: value}}


@pytest.mark.parametrize(("section", "key", "limit"), LIMITS)
def test_each_size_and_count_is_bounded(tmp_path, section, key, limit):
    dotted = key if section is None else f"{section}.{key}"
    config_from_dict(_nested(section, key, limit))  # the limit itself is allowed
    p = tmp_path / "train.yaml"
    p.write_text(
        "iterations: 10\n" + (f"{key}: {limit + 1}\n" if section is None else f"{section}:\n  {key}: {limit + 1}\n")
    )
    line = 2 if section is None else 3
    with pytest.raises(VisposeError) as info:
        load_config(p)
    text = str(info.value)
    assert text.startswith(f"{p}:{line}: {dotted}: expected "), text
    assert f"<= {limit}, got {limit + 1}" in text and "\n" not in text
    assert f"{key}: " in DEFAULTS_YAML and any(
        row.strip().startswith(f"{key}:") and row.rstrip().endswith(f"..{limit}") for row in DEFAULTS_YAML.splitlines()
    ), f"--print-config does not state the limit of {dotted}"


def test_negative_seed_is_refused():
    with pytest.raises(VisposeError, match=r"seed: expected an integer >= 0 and <= 2147483647, got -1"):
        config_from_dict({"seed": -1})


def test_a_stacked_source_names_its_own_file_and_line(tmp_path):
    mine = tmp_path / "mine.yaml"
    mine.write_text("iterations: 10\nmodel:\n  width: 8\n  silhouette_size: 100000\n")
    with pytest.raises(VisposeError) as info:
        load_configs(["paper", str(mine)])
    assert str(info.value).startswith(f"{mine}:4: model.silhouette_size: expected an integer >= 8 and <= 512")


@pytest.mark.parametrize(
    ("text", "expected"),
    [
        (
            "model:\n  silhouette_size: 100000\n",
            "bad.yaml:2: model.silhouette_size: expected an integer >= 8 and <= 512, got 100000",
        ),
        ("num_workers: 500\n", "bad.yaml:1: num_workers: expected an integer >= 0 and <= 64, got 500"),
    ],
)
def test_train_refuses_them_before_training(tmp_path, text, expected):
    """The real command: exit status 2, one line, no run folder (it stops before loading torch)."""
    (tmp_path / "bad.yaml").write_text(text)
    (tmp_path / "train.json").write_text("{}")
    cmd = [sys.executable, "-m", "uwhandles", "train", "--train", "train.json", "-o", "run"]
    cmd += ["--config", "paper", "--config", "bad.yaml"]
    res = subprocess.run(cmd, capture_output=True, text=True, timeout=60, cwd=tmp_path)
    assert res.returncode == 2, res.stderr
    assert res.stderr.count("\n") == 1 and expected in res.stderr and "Traceback" not in res.stderr, res.stderr
    assert not Path(tmp_path / "run").exists()
