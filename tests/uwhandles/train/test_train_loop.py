"""Every SilhoNet-Fisheye variant trains on tiny rendered fisheye data: the loss falls, translation
beats a constant-mean predictor on the training frames, checkpoints round-trip and resume,
predict + eval run, and bad input fails with clear errors."""

from __future__ import annotations

import copy
import functools
import json
from pathlib import Path

import numpy as np
import pytest

torch = pytest.importorskip("torch")

import train_fixtures as tf  # noqa: E402
from paths import ROOT  # noqa: E402

from uwhandles.cli import main as uwh_main  # noqa: E402
from uwhandles.train.config import VARIANTS, config_from_dict  # noqa: E402
from vispose.errors import VisposeError  # noqa: E402

torch.set_num_threads(1)
pytestmark = [pytest.mark.train, pytest.mark.gl, pytest.mark.slow]


def tiny_cfg(variant: str, **changes):
    d = copy.deepcopy(tf.TINY_CONFIG)
    d["variant"] = variant
    d.update(changes)
    return config_from_dict(d)


@functools.cache
def cache_dir() -> str:
    return str(tf.temp_dir("uwh-train-cache-"))


@functools.cache
def trained(variant: str) -> Path:
    """Train ``variant`` once per test process (tiny config, shared render cache); the run folder."""
    from uwhandles.train.loop import train

    ann = tf.tiny_dataset()
    run = tf.temp_dir(f"uwh-run-{variant}-")
    train(tiny_cfg(variant, cache_dir=cache_dir()), ann, tf.tiny_images(), run, val_file=ann)
    return run


def _train_rows(run: Path) -> list[dict]:
    rows = [json.loads(line) for line in (run / "metrics.jsonl").read_text().splitlines()]
    return [r for r in rows if r["kind"] == "train"]


def _predict_cli(run: Path, ann: Path, out: Path) -> None:
    """``uwhandles predict`` with the run's best checkpoint on the tiny dataset, into ``out``."""
    argv = ["predict", "-q", "--checkpoint", str(run / "best.pt"), str(ann), "--images", str(tf.tiny_images())]
    assert uwh_main([*argv, "-o", str(out)]) == 0


@pytest.mark.parametrize("variant", VARIANTS)
def test_variant_learns_and_predicts(variant, tmp_path):
    from uwhandles.train.data import load_roi_set
    from vispose.export.coco_read import load_coco

    assert tf.TINY_CONFIG["downsample"] == 4.0
    run = trained(variant)
    ann = tf.tiny_dataset()
    rows = _train_rows(run)
    assert len(rows) >= 4 and rows[-1]["step"] == tf.TINY_CONFIG["iterations"]
    # the loss falls: the last logged window is well below the first
    assert rows[-1]["total"] < rows[0]["total"] - 0.1, [r["total"] for r in rows]
    if not variant.endswith("_direct"):
        assert rows[-1]["silhouette"] < rows[0]["silhouette"]
    if variant.endswith("_hybrid"):  # direct quaternion, silhouette as an auxiliary loss, no stage 2
        assert rows[-1]["rotation"] < rows[0]["rotation"] and "stage2_rotation" not in rows[-1]
    elif not variant.endswith("_direct"):
        assert "stage2_rotation" in rows[-1]
    for name in ("config.yaml", "last.pt", "best.pt", "summary.json"):
        assert (run / name).is_file(), name
    # best.pt is chosen by the validation ADD-S AUC (higher is better; the score minimised is its negative)
    vals = [json.loads(line) for line in (run / "metrics.jsonl").read_text().splitlines()]
    vals = [r for r in vals if r["kind"] == "val"]
    assert vals and all(r["score"] == -r["adds_auc"] and 0 <= r["adds_auc"] <= 100 for r in vals)
    assert "rotation_apparent_median_deg" in vals[-1]

    # predict on the training frames through the CLI; translation beats a constant-mean predictor
    pred_path = tmp_path / "pred.json"
    _predict_cli(run, ann, pred_path)
    preds = json.loads(pred_path.read_text())
    gt = load_coco(ann)
    by_ann = {a["id"]: i for i, a in enumerate(gt.annotations)}
    # every usable ROI once (not the ignored ones, nor boxes under a pixel at the network's scale:
    # test_predict_says_which_annotations_it_leaves_out)
    usable = load_roi_set(ann, tf.tiny_images(), downsample=4.0, base_variant="baseline", require_poses=False)
    assert sorted(p["annotation_id"] for p in preds) == sorted(usable.ann_ids.tolist())
    assert len(preds) >= len(gt.annotations) - 1
    t_pred = np.array([p["pose"][:3] for p in preds])
    t_gt = np.array([gt.t[by_ann[p["annotation_id"]]] for p in preds])
    err = np.linalg.norm(t_pred - t_gt, axis=1).mean()
    const = np.linalg.norm(t_gt.mean(axis=0) - t_gt, axis=1).mean()
    assert err < 0.5 * const, (err, const)
    q = np.array([p["pose"][3:] for p in preds])
    np.testing.assert_allclose(np.linalg.norm(q, axis=1), 1.0, atol=1e-6)


def test_predict_says_which_annotations_it_leaves_out(tmp_path, capsys, monkeypatch):
    """``uwhandles predict`` leaves out the ROIs it cannot use and says how many, by reason: on the
    tiny set at downsample 4, the one 3 px wide box (visible part of an occluded handle)."""
    from uwhandles.train.predict import predict_file
    from vispose import progress
    from vispose.export.coco_read import load_coco

    monkeypatch.setattr(progress, "_QUIET", False)  # an earlier in-process command may have said -q
    ann = tf.tiny_dataset()
    anns = load_coco(ann).annotations
    narrow = [a["id"] for a in anns if min(a["bbox"][2:]) / tf.TINY_CONFIG["downsample"] < 1.0]
    preds = predict_file(trained("baseline_direct") / "best.pt", ann, tf.tiny_images(), tmp_path / "pred.json")
    assert len(narrow) == 1 and len(preds) + len(narrow) == len(anns)
    assert narrow[0] not in {p["annotation_id"] for p in preds}
    err = capsys.readouterr().err
    assert "1 annotations not predicted (1 box under a pixel at the network's scale)" in err, err


def test_checkpoint_round_trip_and_eval(tmp_path):
    """best.pt reloads to the same outputs; `uwhandles eval` reads the predictions."""
    from uwhandles.train.data import load_roi_set
    from uwhandles.train.predict import infer, load_trained

    run = trained("perspective")
    ann = tf.tiny_dataset()
    a = load_trained(run / "best.pt")
    b = load_trained(run / "best.pt")
    rs = load_roi_set(
        ann,
        tf.tiny_images(),
        downsample=a.cfg.effective_downsample,
        base_variant=a.cfg.base_variant,
        categories=a.categories,
    )
    oa = infer(a.model, a.stage2, rs, a.cfg, torch.device("cpu"))
    ob = infer(b.model, b.stage2, rs, b.cfg, torch.device("cpu"))
    for k in oa:
        np.testing.assert_array_equal(oa[k], ob[k])
    assert a.categories.names == tuple(
        c["name"] for c in sorted(json.loads(ann.read_text())["categories"], key=lambda c: c["id"])
    )
    # state survives save -> load exactly
    for (ka, va), (kb, vb) in zip(
        a.model.state_dict().items(), torch.load(run / "best.pt", weights_only=True)["model"].items()
    ):
        assert ka == kb and torch.equal(va, vb)

    pred = tmp_path / "pred.json"
    _predict_cli(run, ann, pred)
    assert (
        uwh_main(["eval", "-q", "--gt", str(ann), "--pred", f"Perspective={pred}", "-o", str(tmp_path / "eval")]) == 0
    )
    results = json.loads((tmp_path / "eval" / "results.json").read_text())
    assert "Perspective" in json.dumps(results)
    # detections instead of the annotated boxes (--rois): same poses for the same boxes, scores kept
    gt_preds = json.loads(pred.read_text())
    data = json.loads(ann.read_text())
    dets = [
        {"image_id": a["image_id"], "category_id": a["category_id"], "bbox": a["bbox"], "score": 0.5}
        for a in data["annotations"]
        if not a.get("ignore")
    ]
    (tmp_path / "dets.json").write_text(json.dumps(dets))
    pred2 = tmp_path / "pred_rois.json"
    assert (
        uwh_main(
            [
                "predict",
                "-q",
                "--checkpoint",
                str(run / "best.pt"),
                str(ann),
                "--images",
                str(tf.tiny_images()),
                "-o",
                str(pred2),
                "--rois",
                str(tmp_path / "dets.json"),
            ]
        )
        == 0
    )
    roi_preds = json.loads(pred2.read_text())
    assert len(roi_preds) == len(gt_preds) and all(p["score"] == 0.5 and "annotation_id" not in p for p in roi_preds)
    np.testing.assert_allclose([p["pose"] for p in roi_preds], [p["pose"] for p in gt_preds], atol=1e-5)


def test_resume_continues_from_last(tmp_path):
    from uwhandles.train.checkpoint import load_checkpoint
    from uwhandles.train.loop import train

    ann = tf.tiny_dataset()
    run = tmp_path / "run"
    cfg = tiny_cfg("baseline_direct", iterations=20, checkpoint_every=10, log_every=5, cache_dir=cache_dir())
    train(cfg, ann, tf.tiny_images(), run)
    assert load_checkpoint(run / "last.pt")["step"] == 20
    import torch

    first = json.loads((run / "summary.json").read_text())
    assert (first["resumed_at"], first["torch_threads"]) == (0, torch.get_num_threads())  # what a rerun must match
    res = train(
        tiny_cfg("baseline_direct", iterations=30, checkpoint_every=10, log_every=5, cache_dir=cache_dir()),
        ann,
        tf.tiny_images(),
        run,
    )
    assert res.steps == 30
    second = json.loads((run / "summary.json").read_text())
    assert second["resumed_at"] == 20
    assert first["best_step"] == 20 and second["best_step"] == 30 == load_checkpoint(run / "best.pt")["step"]
    steps = [r["step"] for r in _train_rows(run)]
    assert steps == sorted(steps) and steps[-1] == 30 and steps.count(20) == 1
    wider = tiny_cfg(
        "baseline_direct", iterations=40, cache_dir=cache_dir(), model={**tf.TINY_CONFIG["model"], "width": 8}
    )
    with pytest.raises(VisposeError, match="cannot resume"):
        train(wider, ann, tf.tiny_images(), run)
    with pytest.raises(VisposeError, match="not 'perspective'"):
        train(tiny_cfg("perspective", iterations=30, cache_dir=cache_dir()), ann, tf.tiny_images(), run)


def test_corrupt_checkpoint_is_a_clear_error(tmp_path):
    bad = tmp_path / "best.pt"
    bad.write_bytes(b"PK\x03\x04 this is not a checkpoint")
    ann = tf.tiny_dataset()
    with pytest.raises(VisposeError, match="corrupt"):
        from uwhandles.train.predict import load_trained

        load_trained(bad)
    # through the CLI: one line, exit status 2
    assert (
        uwh_main(
            [
                "predict",
                "-q",
                "--checkpoint",
                str(bad),
                str(ann),
                "--images",
                str(tf.tiny_images()),
                "-o",
                str(tmp_path / "p.json"),
            ]
        )
        == 2
    )
    foreign = tmp_path / "foreign.pt"
    torch.save({"weights": torch.zeros(3)}, foreign)
    with pytest.raises(VisposeError, match="not a uwhandles training checkpoint"):
        load_trained(foreign)
    # a truncated real checkpoint
    good = (trained("baseline") / "best.pt").read_bytes()
    cut = tmp_path / "cut.pt"
    cut.write_bytes(good[: len(good) // 2])
    with pytest.raises(VisposeError, match="corrupt"):
        load_trained(cut)


def test_category_missing_from_reference_views(tmp_path):
    from uwhandles.train.predict import predict_file

    ann = tf.tiny_dataset()
    data = json.loads(ann.read_text())
    data["categories"].append(
        {"id": 99, "name": "mysteryhandle", "symmetry": {"discrete": [], "continuous": []}, "diameter": 0.23}
    )
    data["annotations"][0]["category_id"] = 99
    other = tmp_path / "other.json"
    other.write_text(json.dumps(data))
    with pytest.raises(VisposeError, match="'mysteryhandle' is not among the network's reference views"):
        predict_file(trained("baseline") / "best.pt", other, tf.tiny_images(), tmp_path / "p.json")


def test_images_of_another_resolution(tmp_path):
    import cv2

    from uwhandles.train.data import load_roi_set
    from uwhandles.train.predict import predict_file

    ann = tf.tiny_dataset()
    data = json.loads(ann.read_text())
    w, h = data["cameras"][0]["width"], data["cameras"][0]["height"]
    # the COCO file says the image is larger than its camera
    data["images"][0]["width"] = 2 * w
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps(data))
    with pytest.raises(VisposeError, match=f"is {2 * w}x{h} but its camera is {w}x{h}"):
        load_roi_set(bad, tf.tiny_images(), downsample=2.0, base_variant="baseline")
    # the file on disk is of another resolution than the camera
    imgs = tmp_path / "images"
    imgs.mkdir()
    for p in (tf.tiny_images()).iterdir():
        img = cv2.imread(str(p))
        cv2.imwrite(str(imgs / p.name), cv2.resize(img, (w // 2, h // 2)))
    with pytest.raises(VisposeError, match=f"image is {w // 2}x{h // 2} but the calibration is {w}x{h}"):
        predict_file(trained("baseline") / "best.pt", ann, imgs, tmp_path / "p.json")


def test_init_loads_a_local_backbone(tmp_path):
    from uwhandles.train.loop import train
    from uwhandles.train.predict import load_trained

    base = load_trained(trained("baseline") / "best.pt")
    init = tmp_path / "vgg.pt"
    # a torchvision-style state dict: 'features.N.weight' in VGG16 order
    convs = base.model.backbone.conv_layers()
    torch.save({f"features.{2 * i}.weight": c.weight.detach().clone() + 1.0 for i, c in enumerate(convs)}, init)
    ann = tf.tiny_dataset()
    run = tmp_path / "run"
    train(
        tiny_cfg("baseline", iterations=1, lr=1e-12, stage2={"batch_size": 2, "lr": 1e-12}, cache_dir=cache_dir()),
        ann,
        tf.tiny_images(),
        run,
        init=init,
    )
    got = load_trained(run / "last.pt").model.backbone.conv_layers()
    for c_new, c_old in zip(got, convs):
        np.testing.assert_allclose(c_new.weight.detach().numpy(), c_old.weight.detach().numpy() + 1.0, atol=1e-6)
    wrong = tmp_path / "wrong.pt"
    torch.save({"features.0.weight": torch.zeros(64, 3, 3, 3)}, wrong)
    with pytest.raises(VisposeError, match="3x3 convolution weights"):
        train(
            tiny_cfg("baseline", iterations=1, cache_dir=cache_dir()),
            ann,
            tf.tiny_images(),
            tmp_path / "run2",
            init=wrong,
        )
    garbage = tmp_path / "garbage.pt"
    garbage.write_bytes(b"\x80\x02not a torch file")
    with pytest.raises(VisposeError, match="corrupt"):
        train(
            tiny_cfg("baseline", iterations=1, cache_dir=cache_dir()),
            ann,
            tf.tiny_images(),
            tmp_path / "run3",
            init=garbage,
        )


def test_study_writes_the_three_tables(tmp_path):
    """`uwhandles study`: six variants, one config, one report with the paper's three tables."""
    import yaml

    ann = tf.tiny_dataset()
    cfg = copy.deepcopy(tf.TINY_CONFIG)
    cfg.update(iterations=4, log_every=2, val_every=4, checkpoint_every=4)
    cfg_path = tmp_path / "study.yaml"
    cfg_path.write_text(yaml.safe_dump(cfg))
    out = tmp_path / "study"
    argv = [
        "study",
        "-q",
        "--train",
        str(ann),
        "--test",
        str(ann),
        "--images",
        str(tf.tiny_images()),
        "-o",
        str(out),
        "--config",
        str(cfg_path),
    ]
    assert uwh_main(argv) == 0
    report = (out / "report.md").read_text()
    names = ("Baseline", "Projective", "Perspective", "Baseline-Direct", "Projective-Direct", "Perspective-Direct")
    for name in (*names, "Perspective-Hybrid"):
        assert f"| {name} |" in report
    assert "< 5cm" in report and "< 5°" in report and "umichhandle" in report and "ALL" in report
    results = json.loads((out / "results.json").read_text())
    runs = json.loads((out / "study.json").read_text())["variants"]
    assert len(runs) == 7 and results
    # which step best.pt is, and by what (no --val: the final model)
    assert all(r["best_step"] == 4 for r in runs.values())
    assert "| Baseline | 4 | 4 | final model (no --val) |" in report
    for v in VARIANTS:
        assert (out / v / "best.pt").is_file() and (out / v / "predictions.json").is_file()
    assert list((out / "cache").glob("silhouettes-*.npz"))  # one render cache shared by the variants
    assert (out / "tables.tex").is_file() and "| Constant |" in report and "| Box-only |" in report
    assert (out / "box_predictions.json").is_file() and "/ box-only" in report  # the image-free references
    # a second run reuses a trained variant
    assert uwh_main([*argv, "--variants", "baseline"]) == 0
    again = json.loads((out / "study.json").read_text())["variants"]
    assert list(again) == ["baseline"] and not again["baseline"]["trained_now"]


def test_torchrun_ddp_two_processes(tmp_path):
    """`torchrun --nproc_per_node 2 -m uwhandles train` (gloo on the CPU): rank 0 writes the run and
    prints the one summary line, with the losses averaged over the two processes."""
    import os
    import subprocess
    import sys

    import yaml

    ann = tf.tiny_dataset()
    cfg = copy.deepcopy(tf.TINY_CONFIG)
    cfg.update(iterations=4, log_every=2, val_every=4, checkpoint_every=2, cache_dir=cache_dir())
    (tmp_path / "cfg.yaml").write_text(yaml.safe_dump(cfg))
    run = tmp_path / "run"
    cmd = [
        sys.executable,
        "-m",
        "torch.distributed.run",
        "--standalone",
        "--nproc_per_node",
        "2",
        "-m",
        "uwhandles",
        "train",
    ]
    cmd += [
        "--variant",
        "baseline_direct",
        "--train",
        str(ann),
        "--val",
        str(ann),
        "--images",
        str(tf.tiny_images()),
    ]
    cmd += ["-o", str(run), "--config", str(tmp_path / "cfg.yaml")]
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    res = subprocess.run(cmd, capture_output=True, text=True, timeout=120, env=env, cwd=ROOT)
    assert res.returncode == 0, res.stderr[-2000:]
    summaries = [line for line in (res.stdout + res.stderr).splitlines() if "4 steps, loss" in line]
    assert len(summaries) == 1, summaries
    summary = json.loads((run / "summary.json").read_text())
    assert f"loss {summary['first_loss']:.4f} -> {summary['last_loss']:.4f}" in summaries[0]
    steps = [r["step"] for r in _train_rows(run)]
    assert steps == [2, 4]
    from uwhandles.train.checkpoint import load_checkpoint

    assert load_checkpoint(run / "last.pt")["step"] == 4 and (run / "best.pt").is_file()


def test_paper_preset_trains_and_predicts(tmp_path):
    """The paper preset's networks (no normalisation, reference views through the shared backbone,
    ResNet-18 stage 2 on thresholded silhouettes, amodal ROIs, no ROI geometry) train and predict,
    shrunk to the tiny config."""
    from uwhandles.train.loop import train
    from uwhandles.train.predict import load_trained
    from uwhandles.train.presets import merged_dict

    d = merged_dict(["paper"], tf.TINY_CONFIG)
    d.update(variant="perspective", iterations=3, log_every=1, val_every=3, checkpoint_every=3, cache_dir=cache_dir())
    # SilhoNet's decoder outputs at the ROI grid; its InstanceNorm stage 2 needs 64 px silhouettes
    d["model"].update(stage2_width=4, roi_size=64, silhouette_size=64)
    d["references"].update(size=32)
    d["stage2"].update(iterations=4, batch_size=4)
    cfg = config_from_dict(d)
    assert (cfg.model.norm, cfg.references.encoder, cfg.stage2.arch, cfg.roi_box) == (
        "none",
        "shared",
        "resnet18",
        "bbox_amodal",
    )
    assert (cfg.model.fusion, cfg.model.decoder, cfg.references.color, cfg.stage2.schedule) == (
        "silhonet",
        "silhonet",
        True,
        "separate",
    )
    ann = tf.tiny_dataset()
    run = tmp_path / "run"
    res = train(cfg, ann, tf.tiny_images(), run, val_file=ann)
    assert res.steps == 3 and np.isfinite(res.last_loss)
    rows = [json.loads(line) for line in (run / "metrics.jsonl").read_text().splitlines()]
    # stage 2 first, on its own (4 steps at batch 4), then stage 1 without stage-2 steps
    assert [r["stage2_step"] for r in rows if r["kind"] == "stage2"] == [1, 2, 3, 4]
    assert all("stage2_rotation" not in r for r in rows if r["kind"] == "train")
    from uwhandles.train.checkpoint import load_checkpoint

    assert load_checkpoint(run / "last.pt")["stage2_step"] == 4
    lm = load_trained(run / "best.pt")
    assert lm.stage2 is not None and lm.stage2.arch == "resnet18" and lm.stage2.threshold == 0.3
    # resumed with more stage-1 steps: stage 2 is not trained again
    res2 = train(config_from_dict({**d, "iterations": 4}), ann, tf.tiny_images(), run, val_file=ann)
    rows2 = [json.loads(line) for line in (run / "metrics.jsonl").read_text().splitlines()]
    assert res2.steps == 4 and len([r for r in rows2 if r["kind"] == "stage2"]) == 4
    pred = tmp_path / "pred.json"
    _predict_cli(run, ann, pred)
    assert len(json.loads(pred.read_text())) > 0
