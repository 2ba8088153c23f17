"""SilhoNet-Fisheye networks (after Billings & Johnson-Roberson's SilhoNet, adapted as in Sec. III-B).

Stage 1 (:class:`SilhoNetFisheye`):

* a VGG16 backbone and its fused feature map (:mod:`uwhandles.train.backbone`);
* ROI features: the fused map sampled on the variant's ROI grid (:mod:`uwhandles.train.sampling`);
  ``perspective`` first samples a virtual perspective image per ROI and runs the backbone on it;
* the category's rendered reference views, encoded (:class:`ReferenceEncoder`) and concatenated to
  the ROI features;
* a silhouette decoder (no occluded-silhouette branch): ``decoder: upsample`` (transposed
  convolutions from the ROI grid to ``silhouette_size``) or ``silhonet`` (SilhoNet's ``seg_stack``:
  on the concatenated features, one stride-2 convolution down and one transposed convolution
  back, its output at the ROI grid);
* a translation branch: the normalised offset of the object centre in the ROI (no sigmoid,
  clipped to the ROI, i.e. to ``[-1, 1]``) and the distance along the centre ray (metres);
* for ``_direct`` variants, a rotation branch shaped like the translation branch with ``4 x classes``
  outputs; the category's quaternion is picked and L2-normalised. ``_hybrid`` (the paper's proposed
  method, Sec. VI) has that rotation branch *and* the silhouette decoder, whose loss only
  supervises the shared features in training; it needs no stage 2.

Stage 2 (:class:`uwhandles.train.stage2net.SilhouetteToQuaternion`): the apparent orientation
``R_p`` from a silhouette, trained on perfect rendered silhouettes only.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from uwhandles.train.backbone import (
    IMAGENET_MEAN,
    IMAGENET_STD,
    NORMS,
    TORCHVISION_VGG16_CONVS,
    VGGBackbone,
    conv_block,
    load_backbone_init,
    norm_layer,
)
from uwhandles.train.config import TrainConfig
from uwhandles.train.sampling import (
    image_roi_grid,
    image_to_map,
    perspective_grid,
    sample_bilinear,
    tangent_grid,
    tangent_to_pixels,
)
from uwhandles.train.stage2net import STAGE2_ARCHS, SilhouetteToQuaternion, pick_quaternion, resnet18_features

#: Output stride of the ``blocks345`` fused feature map (``silhonet``: 1; :attr:`VGGBackbone.stride`).
FEATURE_STRIDE = 4
#: Length of the per-ROI geometry vector (see :func:`uwhandles.train.data.roi_geometry`).
GEOMETRY_DIM = 4


class ReferenceEncoder(nn.Module):
    """Encodes a category's ``V`` rendered reference views ``(K, V * c, s, s)`` (``c`` = 1 grey or 3
    colour, BGR) to ``(K, out_channels, S, S)``.

    ``shared`` (SilhoNet): each view goes through the stage-1 backbone (the same weights as the
    image); ``resize: interpolate`` resizes its features to the ROI grid and merges the ``V`` maps
    by a 1x1 convolution to ``channels``; ``resize: silhonet`` is SilhoNet's ``mdl_resize_net``:
    per view, max-pooled to ``S - 8`` and two 5x5 transposed convolutions to ``S`` (``2 x channels``,
    then ``channels``), the ``V`` maps concatenated (``V x channels``). Otherwise a small CNN reads
    the views stacked as input channels.
    """

    def __init__(
        self,
        views: int,
        channels: int,
        roi_size: int,
        norm: str = "group",
        backbone: VGGBackbone | None = None,
        *,
        view_channels: int = 1,
        resize: str = "interpolate",
    ) -> None:
        super().__init__()
        self.roi_size = roi_size
        self.views, self.view_channels = views, view_channels
        self.shared = backbone is not None
        self.silhonet_resize = backbone is not None and resize == "silhonet"
        self.out_channels = channels
        if backbone is not None and self.silhonet_resize:
            c = backbone.out_channels
            self.resize_net = nn.Sequential(
                nn.AdaptiveMaxPool2d(roi_size - 8),
                nn.ConvTranspose2d(c, 2 * channels, 5),
                norm_layer(2 * channels, norm),
                nn.ReLU(inplace=True),
                nn.ConvTranspose2d(2 * channels, channels, 5),
                norm_layer(channels, norm),
                nn.ReLU(inplace=True),
            )
            self.out_channels = views * channels
        elif backbone is not None:
            self.merge = nn.Sequential(nn.Conv2d(views * backbone.out_channels, channels, 1), nn.ReLU(inplace=True))
        else:
            self.net = nn.Sequential(
                conv_block(views * view_channels, channels, norm=norm),
                conv_block(channels, channels, stride=2, norm=norm),
                conv_block(channels, channels, norm=norm),
            )

    def forward(self, refs: Tensor, backbone: VGGBackbone | None = None) -> Tensor:
        size = (self.roi_size, self.roi_size)
        if not self.shared:
            return F.interpolate(self.net(refs), size=size, mode="bilinear", align_corners=False)
        assert backbone is not None
        k, _, h, w = refs.shape
        v, c = self.views, self.view_channels
        images = refs.reshape(k * v, c, h, w) - 0.5  # the images' convention: BGR in [-0.5, 0.5]
        feats = backbone(backbone.preprocess(images.expand(k * v, 3, h, w) if c == 1 else images))
        if self.silhonet_resize:
            return self.resize_net(feats).reshape(k, -1, *size)
        feats = F.interpolate(feats, size=size, mode="bilinear", align_corners=False)
        return self.merge(feats.reshape(k, v * feats.shape[1], *size))


class VectorBranch(nn.Module):
    """Two stride-2 convolutions, then FC - ReLU - dropout - FC: the translation / direct-rotation branch."""

    def __init__(
        self, cin: int, roi_size: int, fc_width: int, dropout: float, extra: int, out: int, norm: str = "group"
    ) -> None:
        super().__init__()
        self.conv = nn.Sequential(conv_block(cin, cin, stride=2, norm=norm), conv_block(cin, cin, stride=2, norm=norm))
        flat = cin * ((roi_size + 3) // 4) ** 2
        self.fc = nn.Sequential(nn.Linear(flat + extra, fc_width), nn.ReLU(inplace=True), nn.Dropout(dropout))
        self.out = nn.Linear(fc_width, out)

    def forward(self, x: Tensor, extra: Tensor | None) -> Tensor:
        h = self.conv(x).flatten(1)
        if extra is not None:
            h = torch.cat([h, extra.to(h.dtype)], dim=1)
        return self.out(self.fc(h))


class SilhouetteDecoder(nn.Module):
    """ROI features ``(R, C, S, S)`` to silhouette logits ``(R, 1, out, out)`` by transposed convolutions
    (``dropout`` after the first convolution when above 0)."""

    def __init__(self, cin: int, roi_size: int, out_size: int, norm: str = "group", dropout: float = 0.0) -> None:
        super().__init__()
        layers: list[nn.Module] = [conv_block(cin, cin, norm=norm)]
        if dropout > 0:
            layers.append(nn.Dropout(dropout))
        size = roi_size
        c = cin
        while size < out_size:
            c2 = max(c // 2, 8)
            layers += [nn.ConvTranspose2d(c, c2, 4, stride=2, padding=1), norm_layer(c2, norm), nn.ReLU(inplace=True)]
            c, size = c2, size * 2
        layers.append(nn.Conv2d(c, 1, 3, padding=1))
        self.net = nn.Sequential(*layers)
        self.out_size = out_size

    def forward(self, x: Tensor) -> Tensor:
        y = self.net(x)
        if y.shape[-1] != self.out_size:
            y = F.interpolate(y, size=(self.out_size, self.out_size), mode="bilinear", align_corners=False)
        return y


class SilhoNetDecoder(nn.Module):
    """SilhoNet's silhouette decoder (``seg_stack``) on the concatenated ROI and reference features
    ``(R, C, S, S)``: 2x2 convolution to ``4 h``, 2x2 stride-2 to ``2 h``, two 3x3 to ``h``, dropout,
    2x2 stride-2 transposed convolution to ``h`` and a 1x1 convolution to the logits ``(R, 1, S, S)``
    (``h`` = 2 x ``head_channels``: SilhoNet's 1024-512-256 at ``head_channels: 128``). SilhoNet also instance-normalises
    the one-channel output; here it stays a plain logit."""

    def __init__(self, cin: int, width: int, norm: str = "instance", dropout: float = 0.0) -> None:
        super().__init__()
        self.net = nn.Sequential(
            nn.ZeroPad2d((0, 1, 0, 1)),  # TensorFlow's "SAME" for an even kernel: one more row / column after
            nn.Conv2d(cin, 4 * width, 2),
            norm_layer(4 * width, norm),
            nn.ReLU(inplace=True),
            conv_block(4 * width, 2 * width, stride=2, norm=norm, kernel=2),
            conv_block(2 * width, width, norm=norm),
            conv_block(width, width, norm=norm),
            nn.Dropout(dropout),
            nn.ConvTranspose2d(width, width, 2, stride=2),
            norm_layer(width, norm),
            nn.ReLU(inplace=True),
            nn.Conv2d(width, 1, 1),
        )

    def forward(self, x: Tensor) -> Tensor:
        return self.net(x)


class SilhoNetFisheye(nn.Module):
    """Stage 1 of every variant; see the module docstring.

    ``references``: ``(K, V, s, s)`` in [0, 1]; ``distance_scale``: typical object distance (metres),
    the distance output is ``distance_scale * exp(raw)``.
    """

    def __init__(self, cfg: TrainConfig, n_classes: int, references: Tensor, distance_scale: float = 1.0) -> None:
        super().__init__()
        m = cfg.model
        self.variant = cfg.variant
        self.base_variant = cfg.base_variant
        self.direct = cfg.direct
        self.with_silhouette = cfg.predicts_silhouettes
        self.n_classes = n_classes
        self.roi_size = m.roi_size
        self.silhouette_size = m.silhouette_size
        self.perspective_size = cfg.perspective.size
        self.perspective_focal = cfg.perspective.focal
        self.roi_geometry = m.roi_geometry
        norm = m.effective_head_norm
        self.backbone = VGGBackbone(
            m.width, m.fuse_channels, m.norm, fusion=m.fusion, head_norm=norm, dropout=m.feature_dropout
        )
        self.register_buffer("references", references.float().clone())
        self.register_buffer("distance_scale", torch.tensor(float(distance_scale)))
        rc = cfg.references
        view_channels = rc.view_channels
        shared = self.backbone if rc.encoder == "shared" else None
        self.ref_encoder = ReferenceEncoder(
            references.shape[1] // view_channels,
            rc.channels,
            m.roi_size,
            norm,
            shared,
            view_channels=view_channels,
            resize=rc.resize,
        )
        cin = m.fuse_channels + self.ref_encoder.out_channels
        hc = m.head_channels
        self.trunk = nn.Sequential(conv_block(cin, hc, norm=norm), conv_block(hc, hc, norm=norm))
        extra = GEOMETRY_DIM if m.roi_geometry else 0
        self.translation = VectorBranch(hc, m.roi_size, m.fc_width, m.dropout, extra, 3 * n_classes, norm)
        if self.direct:
            self.rotation = VectorBranch(hc, m.roi_size, m.fc_width, m.dropout, extra, 4 * n_classes, norm)
        self.decoder_on_stack = m.decoder == "silhonet"  # SilhoNet's decoder reads the concatenated features
        if self.with_silhouette and self.decoder_on_stack:
            self.silhouette: nn.Module = SilhoNetDecoder(cin, 2 * hc, norm, m.decoder_dropout)
        elif self.with_silhouette:
            self.silhouette = SilhouetteDecoder(hc, m.roi_size, m.silhouette_size, norm, m.decoder_dropout)

    def distance_scale_tensor(self) -> Tensor:
        scale = self.distance_scale
        assert isinstance(scale, Tensor)
        return scale

    # --- ROI grids -----------------------------------------------------------------------
    def roi_grid(self, batch: dict[str, Tensor], size: int) -> Tensor:
        """Image pixels ``(R, size, size, 2)`` (network-input scale) of the ROI grid of this variant.

        ``baseline``: axis-aligned over the box; ``projective``/``perspective``: the tangent-plane
        box of the ROI mapped onto the fisheye image (both variants see the ROI in that frame).
        """
        return roi_pixel_grid(self.base_variant, batch, size)

    def roi_features(self, batch: dict[str, Tensor]) -> Tensor:
        images = self.backbone.preprocess(batch["images"])
        S = self.roi_size
        if self.base_variant == "perspective":
            P = self.perspective_size
            vgrid = perspective_grid(batch["theta0"], batch["phi0"], batch["camera"], (P, P), self.perspective_focal)
            virtual = sample_bilinear(images, vgrid, batch["roi_image"])
            feats = self.backbone(virtual)
            c = (P - 1) / 2.0
            grid_v = c + self.perspective_focal * tangent_grid(batch["half_tan"].to(torch.float64), (S, S))
            return sample_bilinear(feats, image_to_map(grid_v, self.backbone.stride))
        feats = self.backbone(images)
        grid = self.roi_grid(batch, S)
        return sample_bilinear(feats, image_to_map(grid, self.backbone.stride), batch["roi_image"])

    def forward(self, batch: dict[str, Tensor]) -> dict[str, Tensor]:
        """Predictions for the ROIs of ``batch`` (see :func:`uwhandles.train.data.collate`).

        Returns ``offset (R, 2)`` in ``[-1, 1]``, ``distance (R,)`` metres, and ``silhouette_logits
        (R, 1, s, s)`` (silhouette and ``_hybrid`` variants) and ``quat (R, 4)`` (``_direct``, ``_hybrid``).
        """
        cls = batch["class_index"]
        roi = self.roi_features(batch)
        refs = self.ref_encoder(self.references, self.backbone).index_select(0, cls)
        stack = torch.cat([roi, refs], dim=1)
        h = self.trunk(stack)
        extra = batch["geometry"] if self.roi_geometry else None
        tr = self.translation(h, extra).view(h.shape[0], self.n_classes, 3)
        tr = tr[torch.arange(h.shape[0], device=h.device), cls]
        out = {
            "offset_raw": tr[:, :2],
            "offset": tr[:, :2].clamp(-1.0, 1.0),
            "distance": self.distance_scale_tensor() * torch.exp(tr[:, 2].clamp(-5.0, 5.0)),
        }
        if self.direct:
            out["quat"] = pick_quaternion(self.rotation(h, extra), cls)
        if self.with_silhouette:
            out["silhouette_logits"] = self.silhouette(stack if self.decoder_on_stack else h)
        return out


def roi_pixel_grid(base_variant: str, batch: dict[str, Tensor], size: int) -> Tensor:
    """See :meth:`SilhoNetFisheye.roi_grid` (also used for the silhouette targets)."""
    if base_variant == "baseline":
        return image_roi_grid(batch["boxes"].to(torch.float64), (size, size))
    xy = tangent_grid(batch["half_tan"].to(torch.float64), (size, size))
    return tangent_to_pixels(xy, batch["theta0"], batch["phi0"], batch["camera"].to(torch.float64))


__all__ = [
    "FEATURE_STRIDE",
    "GEOMETRY_DIM",
    "IMAGENET_MEAN",
    "IMAGENET_STD",
    "NORMS",
    "STAGE2_ARCHS",
    "TORCHVISION_VGG16_CONVS",
    "ReferenceEncoder",
    "SilhoNetDecoder",
    "SilhoNetFisheye",
    "SilhouetteDecoder",
    "SilhouetteToQuaternion",
    "VGGBackbone",
    "load_backbone_init",
    "pick_quaternion",
    "resnet18_features",
    "roi_pixel_grid",
]
