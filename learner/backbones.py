"""Patch encoders: a small CNN for CPU-scale fleets, and torchvision's ResNet-18 (the paper's).

Both map a grasp's canonical patch to a feature vector. The candidates of a grasp are each turned
by the grasp's angle about their own centre, so they are not windows of one region: every
candidate is its own patch in the batch.
"""

from __future__ import annotations

from pathlib import Path

import torch
from torch import nn

from learner.errors import WeightsError


def _block(cin: int, cout: int) -> list[nn.Module]:
    """Conv, 2x2 max pool, then batch norm and ReLU on the pooled map: the normalization and its
    backward run on a quarter of the values (the dense pass over a region took a third less time
    than with batch norm before the pool)."""
    return [nn.Conv2d(cin, cout, 3), nn.MaxPool2d(2), nn.BatchNorm2d(cout), nn.ReLU(inplace=True)]


class SmallCNN(nn.Module):
    """Patch -> 128-d feature; no padding anywhere.

    Three blocks of 3x3 convolution and pooling, then one convolution as large as what is left
    (2x2 for a 32-pixel patch). The blocks are narrow (24, 48, 64 channels), the deepest least
    widened: the deeper a layer, the less the 9 candidate windows overlap in it, so work there is
    work the dense pass cannot share.
    """

    out_dim = 128
    widths = (24, 48, 64)

    def __init__(self, patch_size: int = 32, channels: int = 3) -> None:
        super().__init__()
        side = patch_size
        for _ in self.widths:
            side = (side - 2) // 2
        if side < 1:
            raise ValueError(f"the small backbone needs a patch side of at least 22, not {patch_size}")
        layers: list[nn.Module] = []
        cin = channels
        for cout in self.widths:
            layers += _block(cin, cout)
            cin = cout
        self.body = nn.Sequential(*layers, nn.Conv2d(cin, self.out_dim, side), nn.ReLU(inplace=True))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.body(x).flatten(1)


class ResNet18(nn.Module):
    """torchvision's ResNet-18 trunk (512-d), ImageNet weights from a local file if given.

    With channels beyond RGB (depth, view), the first convolution gets inputs for them whose weights
    start at zero: pretrained RGB features are kept as they are, and the rest is learnt from there.
    """

    out_dim = 512

    def __init__(self, pretrained_path: str | None = None, channels: int = 3) -> None:
        super().__init__()
        from torchvision.models import resnet18

        net = resnet18(weights=None)
        if pretrained_path:
            _load_local_weights(net, Path(pretrained_path))
        if channels != 3:
            rgb = net.conv1.weight.data
            net.conv1 = nn.Conv2d(channels, 64, kernel_size=7, stride=2, padding=3, bias=False)
            with torch.no_grad():
                net.conv1.weight.zero_()
                net.conv1.weight[:, :3] = rgb
        self.trunk = nn.Sequential(*list(net.children())[:-2])

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.trunk(x).mean(dim=(2, 3))


def _load_local_weights(net: nn.Module, path: Path) -> None:
    """ImageNet weights from a safetensors file (never a pickle)."""
    if path.suffix != ".safetensors":
        raise WeightsError(f"{path}: pretrained weights must be a .safetensors file (nothing is unpickled)")
    from safetensors.torch import load_file

    state = {k: v for k, v in load_file(str(path)).items() if not k.startswith("fc.")}
    missing, unexpected = net.load_state_dict(state, strict=True)
    if unexpected or [m for m in missing if not m.startswith("fc.")]:
        raise WeightsError(
            f"{path}: not ResNet-18 weights (missing {missing[:3]}, unexpected {unexpected[:3]})"
        )


def make_backbone(
    name: str, patch_size: int, pretrained_path: str | None = None, channels: int = 3
) -> nn.Module:
    if name == "small":
        return SmallCNN(patch_size, channels)
    return ResNet18(pretrained_path, channels)
