"""The paper preset's networks are SilhoNet's (issue #28: fusion, dropout, InstanceNorm, decoder at the
ROI grid, colour reference views through a resize network, ResNet-18 stage 2 with FC 512 and p 0.2),
the improved preset keeps its own, and the seventh variant (``perspective_hybrid``) regresses the
quaternion with the silhouette branch as an auxiliary loss. No rendering: small widths, CPU."""

from __future__ import annotations

import importlib.util

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from paths import ROOT  # noqa: E402
from torch import nn  # noqa: E402

from uwhandles.train import model as M  # noqa: E402
from uwhandles.train.losses import symmetry_tables  # noqa: E402
from uwhandles.train.predict import build_networks  # noqa: E402
from uwhandles.train.presets import load_configs  # noqa: E402
from uwhandles.train.step import stage1_losses  # noqa: E402
from vispose.errors import VisposeError  # noqa: E402
from vispose.models import Symmetry  # noqa: E402

torch.set_num_threads(1)
SMALL = {"model": {"width": 4, "head_channels": 8, "fc_width": 16, "stage2_width": 4}, "references": {"size": 32}}


def _bench():
    spec = importlib.util.spec_from_file_location("train_bench", ROOT / "bench" / "train_bench.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _networks(cfg):
    planes = cfg.references.views * (3 if cfg.references.color else 1)
    refs = torch.zeros(3, planes, cfg.references.size, cfg.references.size, dtype=torch.uint8)
    return build_networks(cfg, 3, refs, 1.0)


def _norms(module: nn.Module) -> set[type]:
    kinds = (nn.GroupNorm, nn.BatchNorm2d, nn.InstanceNorm2d)
    return {type(m) for m in module.modules() if isinstance(m, kinds)}


def test_paper_preset_networks_are_silhonets():
    cfg = load_configs(
        [
            "paper",
        ],
        {"variant": "baseline", **SMALL},
    )
    model, stage2 = _networks(cfg)
    bb = model.backbone
    # fusion: conv4_3 + conv5_3 through 1x1 convolutions to 64 channels, at the input resolution
    assert bb.stride == 1 and bb.out_channels == 64 and len(bb.lateral) == 2
    assert bb(torch.zeros(1, 3, 40, 56)).shape == (1, 64, 40, 56)
    assert isinstance(bb.dropout, nn.Dropout) and bb.dropout.p == 0.5
    # plain VGG16 blocks; InstanceNorm on every other convolution, no other normalisation
    assert _norms(bb.blocks) == set()
    for part in (bb.lateral, model.trunk, model.translation, model.silhouette, model.ref_encoder, stage2):
        assert _norms(part) == {nn.InstanceNorm2d}, part
    # the decoder: SilhoNet's, on the concatenated features, output at the 128 ROI grid, dropout 0.5
    assert isinstance(model.silhouette, M.SilhoNetDecoder) and model.roi_size == 128
    assert [m.p for m in model.silhouette.modules() if isinstance(m, nn.Dropout)] == [0.5]
    stack = torch.zeros(1, 64 + 12 * 32, 128, 128)
    assert model.silhouette(stack).shape == (1, 1, 128, 128)
    # 12 colour views per category, each through the backbone and the resize network, concatenated
    refs = model.ref_encoder(model.references, model.backbone)
    assert model.references.shape[1] == 36 and refs.shape == (3, 12 * 32, 128, 128)
    # stage 2: ResNet-18, dropout 0.2 on its last block flattened, FC 512, FC 4 x classes
    fc = list(stage2.fc)
    assert isinstance(fc[0], nn.Dropout) and fc[0].p == pytest.approx(0.2)
    assert (fc[1].in_features, fc[1].out_features, fc[3].out_features) == (32 * 16, 512, 12)
    q = stage2(torch.rand(2, 1, 128, 128), torch.tensor([0, 2]))
    np.testing.assert_allclose(q.norm(dim=1).detach().numpy(), 1.0, atol=1e-6)
    assert (cfg.stage2.schedule, cfg.stage2.batch_size) == ("separate", 16)
    assert (cfg.min_visib_fract, cfg.min_roi_area, cfg.min_roi_fill) == (0.0, 10.0, 0.01)


def test_improved_preset_keeps_its_networks():
    cfg = load_configs(["improved"], {"variant": "baseline", **SMALL})
    model, stage2 = _networks(cfg)
    assert model.backbone.stride == 4 and len(model.backbone.lateral) == 3
    assert isinstance(model.backbone.dropout, nn.Identity)
    assert isinstance(model.silhouette, M.SilhouetteDecoder) and not model.ref_encoder.shared
    assert _norms(model) == {nn.GroupNorm} and _norms(stage2) == {nn.GroupNorm}
    fc = list(stage2.fc)
    assert (fc[0].out_features, fc[2].p) == (256, 0.5)
    assert (cfg.stage2.schedule, cfg.stage2.batch_size, cfg.min_visib_fract) == ("interleaved", 32, 0.1)


def test_hybrid_regresses_the_quaternion_and_trains_the_silhouette():
    """The paper's proposed method (Sec. VI): direct orientation, the silhouette branch only as a
    training loss that reaches the shared features; no stage 2."""
    cfg = load_configs(
        ["improved", "cpu_small"], {"variant": "perspective_hybrid", "downsample": 16.0, "batch_size": 2}
    )
    assert (cfg.direct, cfg.hybrid, cfg.predicts_silhouettes, cfg.base_variant) == (True, True, True, "perspective")
    model, stage2 = _networks(cfg)
    assert stage2 is None and hasattr(model, "rotation") and hasattr(model, "silhouette")
    batch = _bench().synthetic_batch(cfg, 1, np.random.default_rng(0), torch.device("cpu"))
    out = model(batch)
    assert out["quat"].shape == (2, 4) and out["silhouette_logits"].shape == (2, 1, 32, 32)
    parts = stage1_losses(cfg, out, batch, symmetry_tables([Symmetry()] * 3))
    assert {"offset", "distance", "rotation", "silhouette", "total"} <= set(parts)
    parts["silhouette"].backward()
    grads = [p.grad for p in model.backbone.parameters() if p.grad is not None]
    assert grads and any(float(g.abs().sum()) > 0 for g in grads)  # the auxiliary loss trains the backbone
    assert all(p.grad is None for p in model.rotation.parameters())


@pytest.mark.parametrize(
    ("changes", "match"),
    [
        ({"model": {"roi_size": 64}}, "decoder silhonet outputs at the ROI grid"),
        ({"model": {"roi_size": 32, "silhouette_size": 32}}, "instance norm needs silhouette_size >= 64"),
    ],
)
def test_paper_preset_combinations_are_checked(changes, match):
    with pytest.raises(VisposeError, match=match):
        load_configs(["paper"], changes)


def test_bench_counts_the_seventh_variant_and_its_memory():
    """``bench/train_bench.py --flops`` (meta device): the paper preset's perspective_hybrid has no
    stage 2, and the step's saved bytes and memory bound are counted."""
    import argparse

    args = argparse.Namespace(config=["paper"], width=4, rois_per_image=1, gpu_tflops=100.0)
    r = _bench().flops_variant("perspective_hybrid", args)
    assert r["tflop_per_step"] > 0 and r["stage2_tflop"] == 0 and r["batch"] == 3
    assert 0 < r["stage1_saved_gb"] < r["stage1_memory_bound_gb"]


def test_configs_from_before_the_keys_build_the_same_networks():
    """A run's config.yaml from before issue #28 (here the paper preset as it was: plain VGG16,
    shared grey reference views, ResNet-18 stage 2, model.dropout 0.5) names none of the new keys;
    it must rebuild the networks its checkpoint holds: no normalisation after the backbone either,
    stage 2's one FC layer after dropout model.dropout."""
    from uwhandles.train.config import config_from_dict

    old = {
        "model": {"norm": "none", "width": 4, "roi_size": 16, "head_channels": 8, "fc_width": 16},
        "references": {"views": 12, "encoder": "shared", "size": 32},
        "stage2": {"arch": "resnet18", "threshold": 0.3},
    }
    cfg = config_from_dict(old)
    model, stage2 = _networks(cfg)
    assert _norms(model) == set() and model.backbone.stride == 4
    assert {k for k in stage2.state_dict() if k.startswith("fc.")} == {"fc.1.weight", "fc.1.bias"}
    assert stage2.fc[0].p == 0.5 and _norms(stage2) == {nn.BatchNorm2d}
    small = config_from_dict({"model": {"dropout": 0.0}, "stage2": {"arch": "small"}})
    _, s2 = _networks(small)
    assert [m.p for m in s2.modules() if isinstance(m, nn.Dropout)] == [0.0] and s2.fc[0].out_features == 256


def test_the_study_lists_seven_variants_in_three_groups():
    """``uwhandles study`` trains all seven by default, the hybrid in its own group of the tables;
    the paper's six stay one name away (bench/cpu_study.py's default)."""
    from uwhandles.train.config import PAPER_VARIANTS, VARIANTS
    from uwhandles.train.study import groups_of, parse_variants

    assert parse_variants(None) == VARIANTS and len(VARIANTS) == 7 and VARIANTS[-1] == "perspective_hybrid"
    assert parse_variants(",".join(PAPER_VARIANTS)) == PAPER_VARIANTS and "perspective_hybrid" not in PAPER_VARIANTS
    groups = groups_of(VARIANTS)
    assert [len(g) for g in groups] == [3, 3, 1] and groups[-1] == ["Perspective-Hybrid"]
