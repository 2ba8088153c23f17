"""Shipped presets and ``--config`` composition (later sources override earlier ones, key by key)."""

from __future__ import annotations

import pytest
import yaml

from uwhandles.train.config import VARIANTS, TrainConfig
from uwhandles.train.presets import PRESETS, load_configs, merged_dict, preset_path
from vispose.errors import VisposeError


@pytest.mark.parametrize("name", PRESETS)
def test_every_preset_loads_for_every_variant(name):
    for v in VARIANTS:
        cfg = load_configs([name], {"variant": v})
        assert isinstance(cfg, TrainConfig) and cfg.variant == v


def test_paper_preset_follows_the_paper_and_silhonet():
    cfg = load_configs(["paper"])
    assert cfg.model.roi_geometry is False  # the paper's network has no ROI size/position input
    assert cfg.roi_box == "bbox_amodal"  # VisPose's boxes: all projected mesh vertices
    assert cfg.lr_decay_every == 0 and cfg.grad_clip == 0.0  # neither is in the paper
    assert cfg.model.norm == "none" and cfg.model.width == 64 and cfg.model.head_norm == "instance"
    assert (cfg.model.roi_size, cfg.model.decoder, cfg.model.fusion, cfg.model.fuse_channels) == (
        128,
        "silhonet",
        "silhonet",
        64,
    )
    assert (cfg.model.feature_dropout, cfg.model.decoder_dropout) == (0.5, 0.5)
    assert cfg.references.encoder == "shared" and cfg.references.views == 12 and cfg.references.size == 224
    assert cfg.references.color and cfg.references.resize == "silhonet" and cfg.references.channels == 32
    assert cfg.stage2.arch == "resnet18" and cfg.stage2.threshold == 0.3 and cfg.stage2.norm == "instance"
    assert (cfg.stage2.dropout, cfg.stage2.fc_width, cfg.stage2.global_pool) == (0.2, 512, False)
    assert (cfg.stage2.schedule, cfg.stage2.batch_size, cfg.effective_stage2_iterations) == ("separate", 16, 400000)
    assert (cfg.min_visib_fract, cfg.min_roi_area, cfg.min_roi_fill) == (0.0, 10.0, 0.01)
    assert (cfg.augment.hue, cfg.augment.saturation, cfg.augment.value) == (1.5, 1.5, 1.5)
    assert cfg.iterations == 400000 and cfg.model.silhouette_size == 128 and cfg.best_metric == "adds_auc"
    for v, ds, bs in (("baseline", 3.0, 2), ("projective", 3.0, 2), ("perspective", 2.0, 3)):
        c = load_configs(["paper"], {"variant": v})
        assert (c.effective_downsample, c.effective_batch_size) == (ds, bs)


def test_improved_differs_from_paper_where_the_docs_say():
    paper, improved = load_configs(["paper"]).to_dict(), load_configs(["improved"]).to_dict()
    diff = {
        f"{sec}.{k}" if isinstance(v, dict) else sec
        for sec, v in improved.items()
        for k in (v if isinstance(v, dict) else [None])
        if (paper[sec][k] if isinstance(v, dict) else paper[sec]) != (v[k] if isinstance(v, dict) else v)
    }
    assert diff == {
        "lr_decay_every",
        "grad_clip",
        "min_visib_fract",
        "min_roi_area",
        "min_roi_fill",
        "model.norm",
        "model.head_norm",
        "model.fusion",
        "model.fuse_channels",
        "model.feature_dropout",
        "model.roi_size",
        "model.decoder",
        "model.decoder_dropout",
        "model.roi_geometry",
        "references.size",
        "references.color",
        "references.encoder",
        "references.resize",
        "stage2.arch",
        "stage2.norm",
        "stage2.global_pool",
        "stage2.fc_width",
        "stage2.dropout",
        "stage2.schedule",
        "stage2.batch_size",
        "model.stage2_width",
        "augment.hue",
    }


def test_later_sources_override_earlier_key_by_key(tmp_path):
    mine = tmp_path / "mine.yaml"
    mine.write_text(yaml.safe_dump({"iterations": 10, "model": {"width": 8}}))
    cfg = load_configs(["paper", str(mine)])
    assert cfg.iterations == 10 and cfg.model.width == 8
    assert cfg.model.roi_size == 128 and cfg.model.norm == "none"  # the rest of the section stays the paper's
    assert load_configs([str(mine), "paper"]).iterations == 400000
    d = merged_dict(["cpu_small", "paper"], {"variant": "perspective"})
    assert d["variant"] == "perspective" and d["model"]["width"] == 64 and d["perspective"]["size"] == 96


def test_bad_sources_name_the_file(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text(yaml.safe_dump({"model": {"widht": 8}}))
    with pytest.raises(VisposeError, match="widht") as exc:
        load_configs(["paper", str(bad)])
    assert "bad.yaml" in str(exc.value)
    with pytest.raises(VisposeError, match="neither a config file nor a shipped preset"):
        load_configs(["papper"])
    with pytest.raises(VisposeError, match="not found"):
        load_configs([str(tmp_path / "missing.yaml")])
    assert preset_path("paper").is_file()
