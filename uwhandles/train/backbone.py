"""The stage-1 backbone: VGG16's 13 convolutions and the fusion of their blocks into one feature map.

* ``fusion: blocks345``: blocks 3-5 through 1x1 projections, upsampled to block 3 and summed (stride 4);
* ``fusion: silhonet``: SilhoNet's (``im_vgg16`` in its ``models.py``): ``conv4_3`` and ``conv5_3``
  through 1x1 convolutions (normalised by ``head_norm``), ``conv5_3``'s upsampled to ``conv4_3`` and
  summed, then upsampled to the input resolution (stride 1).

Either is followed by dropout with ``feature_dropout`` (SilhoNet: 0.5 on the sum). The shared
convolution helpers (:func:`conv_block`, :func:`norm_layer`) live here too.
"""

from __future__ import annotations

from typing import Any

import torch
import torch.nn.functional as F
from torch import Tensor, nn

VGG16_LAYERS = (2, 2, 3, 3, 3)
#: ``model.norm`` values: GroupNorm after every convolution, or none (SilhoNet's plain VGG16).
NORMS = ("group", "none")
#: ``model.fusion`` values and the stride of their fused map.
FUSION_STRIDES = {"blocks345": 4, "silhonet": 1}

#: torchvision's VGG16 ``features`` indices of the 13 convolutions (ReLUs and max-pools between).
TORCHVISION_VGG16_CONVS = (0, 2, 5, 7, 10, 12, 14, 17, 19, 21, 24, 26, 28)
#: torchvision's ImageNet preprocessing (RGB in [0, 1]).
IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)


def norm_layer(channels: int, norm: str = "group") -> nn.Module:
    """``group`` (GroupNorm, up to 8 groups), ``instance`` (InstanceNorm with a learnt offset and scale,
    as SilhoNet's ``IN``), ``batch`` or ``none``."""
    if norm == "none":
        return nn.Identity()
    if norm == "instance":
        return nn.InstanceNorm2d(channels, affine=True)
    if norm == "batch":
        return nn.BatchNorm2d(channels)
    return nn.GroupNorm(min(8, channels), channels)


def conv_block(cin: int, cout: int, stride: int = 1, norm: str = "group", kernel: int = 3) -> nn.Sequential:
    """Convolution (``kernel`` square; same padding for odd kernels, none for even), normalisation, ReLU."""
    conv = nn.Conv2d(cin, cout, kernel, stride=stride, padding=(kernel - 1) // 2)
    return nn.Sequential(conv, norm_layer(cout, norm), nn.ReLU(inplace=True))


class VGGBackbone(nn.Module):
    """VGG16 convolution blocks and the fusion of their outputs (``fusion``, see the module docstring).

    The input is the batch's images as :func:`uwhandles.train.data.to_device` makes them (BGR,
    ``[-0.5, 0.5]``); :meth:`preprocess` maps them to what the first convolution expects: the same
    (from scratch) or, after :func:`load_backbone_init` loaded torchvision weights, torchvision's
    preprocessing (RGB in ``[0, 1]``, ImageNet mean / std). The choice lives in buffers, so a
    checkpoint carries it to ``predict``.
    """

    def __init__(
        self,
        width: int,
        fuse_channels: int,
        norm: str = "group",
        *,
        fusion: str = "blocks345",
        head_norm: str = "group",
        dropout: float = 0.0,
    ) -> None:
        super().__init__()
        chans = [width, 2 * width, 4 * width, 8 * width, 8 * width]
        blocks = []
        cin = 3
        for n_layers, c in zip(VGG16_LAYERS, chans):
            layers: list[nn.Module] = []
            for _ in range(n_layers):
                layers.append(conv_block(cin, c, norm=norm))
                cin = c
            blocks.append(nn.Sequential(*layers))
        self.blocks = nn.ModuleList(blocks)
        self.fusion = fusion
        self.stride = FUSION_STRIDES[fusion]
        if fusion == "silhonet":  # SilhoNet's feat_conv4 / feat_conv5: 1x1 convolutions with its norm
            self.lateral = nn.ModuleList(
                [nn.Sequential(nn.Conv2d(c, fuse_channels, 1), norm_layer(fuse_channels, head_norm)) for c in chans[3:]]
            )
        else:
            self.lateral = nn.ModuleList([nn.Conv2d(c, fuse_channels, 1) for c in chans[2:]])
        self.dropout = nn.Dropout(dropout) if dropout > 0 else nn.Identity()
        self.out_channels = fuse_channels
        self.norm = norm
        # identity preprocessing until ImageNet weights are loaded
        self.register_buffer("input_mean", torch.zeros(3))
        self.register_buffer("input_std", torch.ones(3))
        self.register_buffer("input_rgb", torch.zeros(()))
        self._imagenet = False  # mirrors input_rgb as a Python flag (no device sync per forward)
        self.register_load_state_dict_post_hook(lambda module, _keys: module._sync_preprocessing())

    def set_imagenet_preprocessing(self) -> None:
        """Use torchvision's preprocessing from now on (stored with the weights)."""
        self.input_mean.copy_(torch.tensor(IMAGENET_MEAN))  # type: ignore[operator]
        self.input_std.copy_(torch.tensor(IMAGENET_STD))  # type: ignore[operator]
        self.input_rgb.fill_(1.0)  # type: ignore[operator]
        self._imagenet = True

    def _sync_preprocessing(self) -> None:
        rgb = self.input_rgb
        assert isinstance(rgb, Tensor)
        self._imagenet = rgb.device.type != "meta" and bool(rgb.item() > 0.5)

    @property
    def imagenet_preprocessing(self) -> bool:
        """Whether :meth:`preprocess` applies torchvision's ImageNet preprocessing."""
        return self._imagenet

    def preprocess(self, images: Tensor) -> Tensor:
        """``to_device`` images (BGR, ``[-0.5, 0.5]``) to the backbone's input convention."""
        if not self.imagenet_preprocessing:
            return images
        x = images.flip(1) + 0.5  # RGB in [0, 1]
        mean = self.input_mean.to(x.dtype).view(1, 3, 1, 1)  # type: ignore[operator]
        std = self.input_std.to(x.dtype).view(1, 3, 1, 1)  # type: ignore[operator]
        return (x - mean) / std

    def block_outputs(self, x: Tensor) -> list[Tensor]:
        """The outputs of the five blocks (``conv1_2 .. conv5_3`` after ReLU) of preprocessed ``x``."""
        outs = []
        for i, block in enumerate(self.blocks):
            if i > 0:
                x = F.max_pool2d(x, 2, ceil_mode=True)
            x = block(x)
            outs.append(x)
        return outs

    def forward(self, x: Tensor) -> Tensor:
        """Fused features of preprocessed images ``x`` at :attr:`stride` (4, or 1: ``x``'s size)."""
        feats = self.block_outputs(x)[2 if self.fusion == "blocks345" else 3 :]
        size = feats[0].shape[-2:]
        fused = self.lateral[0](feats[0])
        for lat, f in zip(self.lateral[1:], feats[1:]):
            fused = fused + F.interpolate(lat(f), size=size, mode="bilinear", align_corners=False)
        fused = self.dropout(fused)
        if self.stride == 1:
            fused = F.interpolate(fused, size=x.shape[-2:], mode="bilinear", align_corners=False)
        return F.relu(fused)

    def conv_layers(self) -> list[nn.Conv2d]:
        """The 13 3x3 convolutions in order (for ``--init``)."""
        return [m for m in self.blocks.modules() if isinstance(m, nn.Conv2d)]


def _torchvision_vgg16(state: dict[str, Any]) -> bool:
    """True for a state dict in torchvision's ``vgg16`` layout (``features.N.weight`` at VGG16's indices)."""
    return all(f"features.{i}.weight" in state for i in TORCHVISION_VGG16_CONVS)


def load_backbone_init(backbone: VGGBackbone, state: dict[str, Any], where: str) -> int:
    """Copy a local checkpoint's 3x3 convolutions onto ``backbone``; returns how many tensors.

    * torchvision's ``vgg16`` state dict as distributed (``features.{0,2,5,...,28}.weight/bias``,
      ``classifier.*`` ignored): the 13 convolutions by index, and the backbone switches to
      torchvision's preprocessing (RGB, ImageNet mean / std; :meth:`VGGBackbone.preprocess`).
      Without normalisation layers (``model.norm: none``, the ``paper`` preset) the loaded
      convolutions are exactly VGG16's ``features`` up to ``conv5_3``;
    * our own ``backbone.*`` keys (a stage-1 checkpoint's ``model``), preprocessing included;
    * any other state dict whose 4-D 3x3 weights come in VGG16 order (no preprocessing change).

    Shapes must match; raises ``ValueError`` otherwise.
    """
    convs = backbone.conv_layers()
    if any(k.startswith("backbone.") for k in state):
        state = {k[len("backbone.") :]: v for k, v in state.items() if k.startswith("backbone.")}
        backbone.load_state_dict(state, strict=False)
        return len(state)
    imagenet = _torchvision_vgg16(state)
    if imagenet:
        keys = [f"features.{i}.weight" for i in TORCHVISION_VGG16_CONVS]
    else:
        keys = [k for k, v in state.items() if isinstance(v, Tensor) and v.dim() == 4 and v.shape[-1] == 3]
    if len(keys) < len(convs):
        raise ValueError(f"{where}: {len(keys)} 3x3 convolution weights, the backbone needs {len(convs)}")
    n = 0
    with torch.no_grad():
        for conv, key in zip(convs, keys):
            w = state[key]
            if not isinstance(w, Tensor) or tuple(w.shape) != tuple(conv.weight.shape):
                shape = tuple(w.shape) if isinstance(w, Tensor) else type(w).__name__
                raise ValueError(f"{where}: {key} has shape {shape}, the backbone needs {tuple(conv.weight.shape)}")
            conv.weight.copy_(w)
            n += 1
            bias = state.get(key[: -len("weight")] + "bias")
            if isinstance(bias, Tensor) and conv.bias is not None and bias.shape == conv.bias.shape:
                conv.bias.copy_(bias)
                n += 1
    if imagenet:
        backbone.set_imagenet_preprocessing()
    return n


__all__ = [
    "FUSION_STRIDES",
    "IMAGENET_MEAN",
    "IMAGENET_STD",
    "NORMS",
    "TORCHVISION_VGG16_CONVS",
    "VGG16_LAYERS",
    "VGGBackbone",
    "conv_block",
    "load_backbone_init",
    "norm_layer",
]
