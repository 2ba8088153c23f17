"""Stage 2 of the silhouette variants: the apparent orientation ``R_p`` from a silhouette.

``arch: resnet18`` is SilhoNet's second stage (``quat_res`` in its ``models.py``): ResNet-18 on the
one-channel silhouette, then dropout (SilhoNet keeps 0.8: ``stage2.dropout: 0.2``) on the last
residual block, FC ``fc_width`` (SilhoNet: 512) and FC ``4 x classes``; SilhoNet flattens the last
map (``global_pool: false``) and normalises every convolution with InstanceNorm (``norm:
instance``). ``arch: small`` is four blocks of two 3x3 convolutions and FC ``fc_width``.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from uwhandles.train.backbone import conv_block, norm_layer

#: ``stage2.arch`` values.
STAGE2_ARCHS = ("small", "resnet18")


def pick_quaternion(raw: Tensor, class_index: Tensor) -> Tensor:
    """The category's quaternion from ``(R, 4 K)`` outputs, L2-normalised ``(R, 4)`` (both stages' heads)."""
    q = raw.view(raw.shape[0], -1, 4)[torch.arange(raw.shape[0], device=raw.device), class_index]
    return F.normalize(q, dim=1, eps=1e-8)


class _BasicBlock(nn.Module):
    """ResNet's basic block (two 3x3 convolutions with ``norm``, identity or 1x1 projection shortcut)."""

    def __init__(self, cin: int, cout: int, stride: int, norm: str = "batch") -> None:
        super().__init__()
        self.conv1 = nn.Conv2d(cin, cout, 3, stride=stride, padding=1, bias=False)
        self.bn1 = norm_layer(cout, norm)
        self.conv2 = nn.Conv2d(cout, cout, 3, padding=1, bias=False)
        self.bn2 = norm_layer(cout, norm)
        self.down: nn.Module = nn.Identity()
        if stride != 1 or cin != cout:
            self.down = nn.Sequential(nn.Conv2d(cin, cout, 1, stride=stride, bias=False), norm_layer(cout, norm))

    def forward(self, x: Tensor) -> Tensor:
        y = F.relu(self.bn1(self.conv1(x)), inplace=True)
        return F.relu(self.bn2(self.conv2(y)) + self.down(x), inplace=True)


def resnet18_features(width: int = 64, norm: str = "batch") -> tuple[nn.Sequential, int]:
    """ResNet-18's convolutional part for one-channel input (``width`` 64 is ResNet-18); its output channels."""
    layers: list[nn.Module] = [
        nn.Conv2d(1, width, 7, stride=2, padding=3, bias=False),
        norm_layer(width, norm),
        nn.ReLU(inplace=True),
        nn.MaxPool2d(3, stride=2, padding=1),
    ]
    cin = width
    for i, c in enumerate((width, 2 * width, 4 * width, 8 * width)):
        layers += [_BasicBlock(cin, c, 1 if i == 0 else 2, norm), _BasicBlock(c, c, 1, norm)]
        cin = c
    return nn.Sequential(*layers), cin


class SilhouetteToQuaternion(nn.Module):
    """Stage 2: silhouette ``(R, 1, s, s)`` in [0, 1] to the apparent orientation quaternion ``(R, 4)``.

    See the module docstring for ``arch``; ``norm`` is resnet18's (``batch`` | ``instance``) and
    ``small``'s (``group`` | ``instance`` | ``none``); ``size``: the silhouettes' (for the flattened
    map of ``global_pool: false``). ``threshold``: the input is binarised at this probability
    (SilhoNet: 0.3) in training and prediction alike; ``None`` reads it as is.
    """

    def __init__(
        self,
        width: int,
        n_classes: int,
        dropout: float = 0.5,
        *,
        arch: str = "small",
        threshold: float | None = None,
        norm: str = "group",
        fc_width: int | None = None,
        global_pool: bool = True,
        size: int = 128,
    ) -> None:
        super().__init__()
        self.threshold = threshold
        self.arch = arch
        out = 4 * n_classes
        if fc_width is None:  # the arch's own: resnet18's one FC layer, small's FC 256
            fc_width = 0 if arch == "resnet18" else 256
        if arch == "resnet18":
            self.features, cin = resnet18_features(width, norm)
            self.pool = 1 if global_pool else max(1, -(-size // 32))
            flat = cin * self.pool**2
            head: list[nn.Module] = [nn.Dropout(dropout)]
            head += (
                [nn.Linear(flat, fc_width), nn.ReLU(inplace=True), nn.Linear(fc_width, out)]
                if fc_width
                else [nn.Linear(flat, out)]
            )
            self.fc = nn.Sequential(*head)
            return
        chans = [width, 2 * width, 4 * width, 8 * width]
        layers: list[nn.Module] = []
        cin = 1
        for c in chans:
            layers += [conv_block(cin, c, norm=norm), conv_block(c, c, norm=norm), nn.MaxPool2d(2)]
            cin = c
        self.features = nn.Sequential(*layers)
        self.pool = 4
        flat = cin * 16
        if not fc_width:
            self.fc = nn.Sequential(nn.Dropout(dropout), nn.Linear(flat, out))
            return
        self.fc = nn.Sequential(
            nn.Linear(flat, fc_width), nn.ReLU(inplace=True), nn.Dropout(dropout), nn.Linear(fc_width, out)
        )

    def prepare(self, silhouettes: Tensor) -> Tensor:
        """The network's input: thresholded at :attr:`threshold` (when set), centred on 0."""
        if self.threshold is not None:
            silhouettes = (silhouettes > self.threshold).to(silhouettes.dtype)
        return silhouettes - 0.5

    def forward(self, silhouettes: Tensor, class_index: Tensor) -> Tensor:
        h = F.adaptive_avg_pool2d(self.features(self.prepare(silhouettes)), self.pool).flatten(1)
        return pick_quaternion(self.fc(h), class_index)


__all__ = ["STAGE2_ARCHS", "SilhouetteToQuaternion", "pick_quaternion", "resnet18_features"]
