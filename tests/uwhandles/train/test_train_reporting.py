"""What training reports (issue #28 §2): ``--print-config`` resolves ``--config`` and matches the
docs' preset table; validation uses the training's offset loss; ``best_metric`` offers the
tables' thresholds; under ``torchrun`` the summary is printed once with the processes' mean; the
ROI filter of the paper preset (SilhoNet's area and fill)."""

from __future__ import annotations

import argparse
import re
from types import SimpleNamespace

import numpy as np
import pytest
import yaml

torch = pytest.importorskip("torch")

from paths import ROOT  # noqa: E402

from uwhandles.cli import main as uwh_main  # noqa: E402
from uwhandles.train import loop  # noqa: E402
from uwhandles.train.config import config_from_dict  # noqa: E402
from uwhandles.train.losses import symmetry_tables  # noqa: E402
from vispose import spherical  # noqa: E402
from vispose.models import Symmetry  # noqa: E402
from vispose.transforms import matrix_to_quat, rotvec_to_matrix  # noqa: E402

torch.set_num_threads(1)
DOC = ROOT / "docs" / "training.md"
CELL_KEY = re.compile(r"`([a-z0-9_.]+): ([^`]*)`")


def _printed(capsys, *argv: str) -> dict:
    assert uwh_main(["train", "--print-config", *argv]) == 0
    return yaml.safe_load(capsys.readouterr().out)


def _lookup(cfg: dict, dotted: str):
    node = cfg
    for part in dotted.split("."):
        node = node[part]
    return node


def _preset_rows() -> list[list[str]]:
    text = DOC.read_text(encoding="utf-8")
    table = text[text.index("| setting | paper / SilhoNet (source) |") :].split("\n\n")[0]
    return [[c.strip() for c in line.strip("|").split(" | ")] for line in table.splitlines()[2:]]


def test_print_config_resolves_the_presets(capsys):
    paper = _printed(capsys, "--config", "paper", "--variant", "perspective")
    assert paper["variant"] == "perspective" and paper["model"]["norm"] == "none"
    assert paper["model"]["fusion"] == "silhonet" and paper["stage2"]["schedule"] == "separate"
    stacked = _printed(capsys, "--config", "paper", "--config", "cpu_small")
    assert stacked["model"]["width"] == 8 and stacked["model"]["norm"] == "none"
    assert _printed(capsys)["model"]["norm"] == "group"  # no --config: the defaults


@pytest.mark.parametrize(("column", "preset"), [(2, "paper"), (3, "improved")])
def test_docs_preset_table_matches_print_config(capsys, column, preset):
    cfg = _printed(capsys, "--config", preset)
    rows = _preset_rows()
    assert len(rows) >= 20
    checked = 0
    for row in rows:
        assert len(row) == 5, row
        assert re.search(r"Sec\. I|\.py|\.json|issue 20", row[1]), f"row {row[0]!r} names no source"
        for key, value in CELL_KEY.findall(row[column]):
            assert _lookup(cfg, key) == yaml.safe_load(value), (preset, row[0], key)
            checked += 1
    assert checked >= 30


class _Rois(SimpleNamespace):
    """The fields of a :class:`uwhandles.train.data.RoiSet` that validation reads."""

    def __len__(self) -> int:
        return len(self.class_index)


def _fake_roiset(n: int) -> _Rois:
    q = np.tile([1.0, 0.0, 0.0, 0.0], (n, 1))
    return _Rois(offset=np.zeros((n, 2)), distance=np.ones(n), q_apparent=q, class_index=np.zeros(n, dtype=np.int64))


def test_validate_uses_the_training_offset_loss(monkeypatch):
    """Offsets 0.01 off in x and y: smooth-L1 (beta 0.05) gives 2 * 0.5 * 0.01^2 / 0.05 = 0.002
    per ROI, where plain L1 gave 0.02; ``best_metric`` picks the table's percentage."""
    n = 4
    outs = {
        "offset": np.full((n, 2), 0.01),
        "offset_raw": np.full((n, 2), 0.01),
        "distance": np.ones(n),
        "q_apparent": np.tile([1.0, 0.0, 0.0, 0.0], (n, 1)),
    }
    monkeypatch.setattr(loop, "infer", lambda *a, **k: outs)
    monkeypatch.setattr(loop, "poses_from_outputs", lambda *a: (np.tile(np.eye(3), (n, 1, 1)), np.ones((n, 3))))
    errors = {"adds_auc": 40.0, "translation_5cm": 70.0, "rotation_10deg": 20.0}
    monkeypatch.setattr(loop, "_pose_errors", lambda *a: dict(errors))
    tables = symmetry_tables([Symmetry()])
    for metric, score in (("adds_auc", -40.0), ("translation_5cm", -70.0), ("rotation_10deg", -20.0)):
        cfg = config_from_dict({"best_metric": metric})
        res = loop.validate(cfg, None, None, _fake_roiset(n), None, tables, torch.device("cpu"))
        assert res["offset"] == pytest.approx(0.002) and res["score"] == score
    cfg = config_from_dict({"best_metric": "loss"})
    res = loop.validate(cfg, None, None, _fake_roiset(n), None, tables, torch.device("cpu"))
    assert res["score"] == res["loss"] == pytest.approx(0.002 + res["rotation"])


def test_pose_errors_give_the_tables_thresholds():
    """Two ROIs: one 3 cm off (and R_p 1.7 deg off with it), one 7 cm off along its ray and turned
    20 deg: half under 5 cm (Table I), half of R_p under 10 deg (Table II)."""
    R = np.tile(np.eye(3), (2, 1, 1))
    t = np.array([[0.0, 0.0, 1.0], [0.0, 0.0, 1.0]])
    q_apparent = np.stack([matrix_to_quat(m) for m in spherical.apparent_rotation(R, t)])
    roiset = _Rois(
        t=t,
        R=R,
        q_apparent=q_apparent,
        class_index=np.zeros(2, dtype=np.int64),
        categories=SimpleNamespace(symmetries=[Symmetry()]),
    )
    R_pred = np.stack([np.eye(3), rotvec_to_matrix([0.0, 0.0, np.radians(20.0)])])
    t_pred = t + np.array([[0.03, 0.0, 0.0], [0.0, 0.0, 0.07]])
    errs = loop._pose_errors(roiset, R_pred, t_pred, None)
    assert errs["translation_5cm"] == 50.0 and errs["rotation_10deg"] == 50.0


def _reduce_worker(rank: int, init: str, out: str) -> None:
    import torch.distributed as dist

    dist.init_process_group("gloo", init_method=init, rank=rank, world_size=2)
    info = loop.DistInfo(rank, 2, rank)
    values = loop.mean_over_ranks([float(rank), 10.0 * rank + 1.0], info, torch.device("cpu"))
    np.save(f"{out}-{rank}.npy", np.array(values))
    dist.destroy_process_group()


def test_mean_over_ranks_averages_two_gloo_processes(tmp_path):
    import torch.multiprocessing as mp

    out = str(tmp_path / "mean")
    mp.spawn(_reduce_worker, args=(f"file://{tmp_path / 'store'}", out), nprocs=2, join=True)
    for rank in (0, 1):
        np.testing.assert_allclose(np.load(f"{out}-{rank}.npy"), [0.5, 6.0])
    assert loop.mean_over_ranks([1.0, 2.0], loop.DistInfo(), torch.device("cpu")) == [1.0, 2.0]


@pytest.mark.parametrize("main", [True, False])
def test_summary_line_only_from_rank_0(monkeypatch, tmp_path, capsys, main):
    from uwhandles.cli import cmd_train

    def fake_train(cfg, *a, **k):
        return loop.TrainResult(tmp_path, tmp_path / "best.pt", tmp_path / "last.pt", 5, 1.0, 0.5, None, main)

    monkeypatch.setattr(loop, "train", fake_train)
    args = argparse.Namespace(
        print_config=False,
        train=str(tmp_path / "train.json"),
        output=str(tmp_path / "run"),
        config=None,
        variant=None,
        iterations=None,
        device="cpu",
        images=str(tmp_path),
        val=None,
        val_images=None,
        init=None,
        restart=False,
        allow_outside=False,
    )
    assert cmd_train.run(args) == 0
    captured = capsys.readouterr()
    assert ("loss 1.0000 -> 0.5000" in captured.out + captured.err) == main


def test_resumed_metrics_drop_a_separate_stage_2_beyond_its_checkpoint(tmp_path):
    import json

    from uwhandles.train.runlog import read_metrics

    path = tmp_path / "metrics.jsonl"
    rows = [{"kind": "stage2", "step": 0, "stage2_step": k} for k in (1, 2, 3, 4)]
    rows += [{"kind": "train", "step": s} for s in (2, 4)]
    path.write_text("".join(json.dumps(r) + "\n" for r in rows))
    kept = read_metrics(path, 2, 3)
    assert [r.get("stage2_step", r["step"]) for r in kept] == [1, 2, 3, 2]
    assert len(read_metrics(path, 4)) == 6


def test_roi_filter_is_silhonets_area_and_fill():
    from uwhandles.train.data import roi_passes

    edges = np.array([0.0, 0.0, 4.0, 2.0])  # 8 px^2 at network scale
    ann = {"bbox": [0, 0, 40, 20], "area": 10}  # 10 of 800 px visible: fill 0.0125
    assert not roi_passes(ann, edges, 10.0, 0.0)
    assert roi_passes(ann, edges, 8.0, 0.01)
    assert not roi_passes(ann, edges, 8.0, 0.02)
    assert roi_passes({"bbox": [0, 0, 40, 20]}, edges, 0.0, 0.5)  # no area: the fill test passes
