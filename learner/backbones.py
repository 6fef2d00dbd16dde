"""Image encoders: a small fully convolutional CNN, and torchvision's ResNet-18.

Both map a patch to a feature vector and a larger region to a map of features, one per window of
patch size at the backbone's stride, so the 9 candidate patches cost one pass (`dense`). For the
small CNN (valid convolutions, pools aligned to its stride of 8) the dense map equals cropping
each window exactly; for ResNet-18 (padded convolutions) it is a close approximation.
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
    """Patch -> 128-d feature; stride 8; no padding anywhere.

    Three blocks of 3x3 convolution and pooling, then one convolution as large as what is left
    (2x2 for a 32-pixel patch). The blocks are narrow (24, 48, 64 channels), the deepest least
    widened: the deeper a layer, the less the 9 candidate windows overlap in it, so work there is
    work the dense pass cannot share.
    """

    stride = 8
    out_dim = 128
    widths = (24, 48, 64)

    def __init__(self, patch_size: int = 32) -> None:
        super().__init__()
        side = patch_size
        for _ in self.widths:
            side = (side - 2) // 2
        if patch_size % self.stride or side < 1:
            raise ValueError(f"the small backbone needs a patch side that is a multiple of 8 and at least 24, not {patch_size}")
        layers: list[nn.Module] = []
        cin = 3
        for cout in self.widths:
            layers += _block(cin, cout)
            cin = cout
        self.body = nn.Sequential(*layers, nn.Conv2d(cin, self.out_dim, side), nn.ReLU(inplace=True))

    def dense(self, x: torch.Tensor, patch_size: int, step: int) -> torch.Tensor:
        """(B, 3, H, W) -> (B, C, h, w): features of every patch window, `step` cells apart."""
        return self.body(x)[:, :, ::step, ::step] if step > 1 else self.body(x)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.body(x).flatten(1)


class ResNet18(nn.Module):
    """torchvision's ResNet-18 trunk (512-d), ImageNet weights from a local file if given."""

    stride = 32
    out_dim = 512

    def __init__(self, pretrained_path: str | None = None) -> None:
        super().__init__()
        from torchvision.models import resnet18

        net = resnet18(weights=None)
        if pretrained_path:
            _load_local_weights(net, Path(pretrained_path))
        self.trunk = nn.Sequential(*list(net.children())[:-2])

    def dense(self, x: torch.Tensor, patch_size: int, step: int) -> torch.Tensor:
        fmap = self.trunk(x)
        k = patch_size // self.stride
        return nn.functional.avg_pool2d(fmap, kernel_size=k, stride=step)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.trunk(x).mean(dim=(2, 3))


def _load_local_weights(net: nn.Module, path: Path) -> None:
    """ImageNet weights from a safetensors file (never a pickle)."""
    if path.suffix != ".safetensors":
        raise WeightsError(f"{path}: pretrained weights must be a .safetensors file (nothing is unpickled)")
    from safetensors.torch import load_file

    state = {k: v for k, v in load_file(str(path)).items() if not k.startswith("fc.")}
    missing, unexpected = net.load_state_dict(state, strict=False)
    if unexpected or [m for m in missing if not m.startswith("fc.")]:
        raise WeightsError(f"{path}: not ResNet-18 weights (missing {missing[:3]}, unexpected {unexpected[:3]})")


def make_backbone(name: str, patch_size: int, pretrained_path: str | None = None) -> nn.Module:
    if name == "small":
        return SmallCNN(patch_size)
    return ResNet18(pretrained_path)
