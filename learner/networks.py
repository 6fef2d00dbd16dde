"""GPN, NMN and Robust-Grasp (GPN marginalized over the candidate patches with NMN's weights).

P(g | I_P, theta, R) = sum_k P(g | patch_k, theta) * P(z = k | R)

The NMN's P(z = k | R) is either the paper's free weight per candidate, or (`noise="gaussian"`)
a continuous 2-D offset distribution, N(mu, sigma^2 I) with mu and sigma from the network,
discretized on the candidate centres as quadrature nodes: three numbers per grasp instead of one
per candidate, and a mean offset that can lie between the centres.
"""

from __future__ import annotations

import math

import torch
from torch import nn

from learner.backbones import make_backbone
from learner.config import ModelConfig
from learner.errors import LearnerError
from learner.patches import candidate_offsets

SCENE_DIM = 64
# Patches per GPN pass wherever many are judged at once (a scene's candidates, held-out episodes,
# the warm-up's precomputed scores). Small enough that a pass's activations stay in the CPU's
# cache (in eval mode the GPN takes each patch both ways round, so a pass holds twice this many):
# a scene of 2,592 patches scored in 0.29 s at 256 a pass and 0.73 s at 2,048, and Robust-Grasp
# judged 100 episodes in 0.15 s at 28 episodes (252 patches) a pass and 0.27 s at 256 (2,304)
# (bench/learner.py, on this project's 2-core CPU; not measured on a GPU).
PATCHES_PER_PASS = 256
# The Gaussian noise head's smallest spread, in units of the candidate spacing. The narrower a
# discretized Gaussian, the more its mean snaps to the nearest node (at 0.4 spacings it is off by
# at most 0.085 of a spacing); the wider, the more weight an offset near the grid's edge puts on
# inner nodes, which pushes the fitted mean outwards (seen at 0.5: a 6-px error fitted at 7.6 px
# on a 5x5 grid 4 px apart). It starts a little wider than this.
MIN_SIGMA = 0.4
START_SIGMA = 0.6


class GraspPredictionNetwork(nn.Module):
    """A backbone on the canonical patch of a grasp (learner/patches.py); one logit of success.

    A patch turned by 180 degrees is the same grasp (the jaws closing from the other side).
    Training shows the network half its patches turned (learner/augment.py); in eval mode
    (judging, and the scores training holds fixed: the NMN's warm-up, calibration) it scores a
    grasp by the mean logit of its patch both ways, so that the two views of one grasp cannot
    disagree. Measured on the unseen homes of `fleet experiment paper --scale medium` (seed 0, a
    GPN on the executed patches of 5,946 episodes, three training seeds): held-out AUC 0.787,
    0.796, 0.778 one way and 0.799, 0.807, 0.793 both ways (docs/learning.md, section 12).
    """

    def __init__(self, config: ModelConfig) -> None:
        super().__init__()
        self.config = config
        self.backbone = make_backbone(
            config.backbone, config.patch_size, config.pretrained_path, config.channels
        )
        d = self.backbone.out_dim
        self.head = nn.Sequential(nn.Linear(d, 256), nn.ReLU(inplace=True), nn.Linear(256, 1))

    def forward(self, patches: torch.Tensor) -> torch.Tensor:
        """(B, C, P, P) -> (B,) logits; in eval mode, the mean over the patch and its half turn."""
        if self.training:
            return self.one_way(patches)
        return 0.5 * (self.one_way(patches) + self.one_way(torch.flip(patches, dims=(-2, -1))))

    def one_way(self, patches: torch.Tensor) -> torch.Tensor:
        """(B, C, P, P) -> (B,) logits of the patches as they are, as training sees them."""
        return self.head(self.backbone(patches.contiguous(memory_format=torch.channels_last))).squeeze(1)

    def candidates(self, patches: torch.Tensor) -> torch.Tensor:
        """(B, K, C, P, P) canonical patches of the K candidates -> (B, K) logits, in one batch."""
        b, k = patches.shape[:2]
        return self.forward(patches.reshape(b * k, *patches.shape[2:])).view(b, k)


class NoiseModelNetwork(nn.Module):
    """Whole-scene feature + one-hot robot id + raw grasp pixel -> 3 FC layers -> a distribution
    over the candidates: a softmax (the paper's), or a Gaussian offset discretized on them."""

    def __init__(self, config: ModelConfig) -> None:
        super().__init__()
        self.config = config
        self.n_robots = len(config.robot_ids)
        self.scene = _scene_encoder(config)
        d = SCENE_DIM if config.backbone == "small" else 512
        h1, h2 = config.nmn_hidden
        # Grid: a logit per candidate. Gaussian: the offset's mean (u, v, in spacings) and spread.
        outputs = config.candidates if config.noise == "grid" else 3
        self.fc = nn.Sequential(
            nn.Linear(d + self.n_robots + 2, h1),
            nn.ReLU(inplace=True),
            nn.Linear(h1, h2),
            nn.ReLU(inplace=True),
            nn.Linear(h2, outputs),
        )
        # The one-hot also reaches the outputs directly: a robot's own error is learnt as fast as
        # what all robots share, so the softmax does not saturate on the shared compromise first.
        self.robot_skip = nn.Linear(max(self.n_robots, 1), outputs, bias=False)
        # A robot's error that changes over its life: per robot, outputs linear in the grasp's age.
        self.robot_drift = nn.Linear(max(self.n_robots, 1), outputs, bias=False) if config.drift else None
        # A robot's error as a field over the image: per robot, outputs linear in the grasp's
        # pixel, measured from the image centre (two inputs per robot, robot after robot).
        self.robot_field = (
            nn.Linear(2 * max(self.n_robots, 1), outputs, bias=False) if config.pixel_field else None
        )
        self.scene_norm = nn.LayerNorm(d)
        nodes = candidate_offsets(1.0, config.grid)  # the candidate centres, in spacings
        self.register_buffer("nodes", torch.tensor(nodes, dtype=torch.float32), persistent=False)
        # Start from a prior that favours the commanded patch (a robot is roughly calibrated):
        # on the grid P(z = 0) = 0.5 and the rest even; the Gaussian centred on it, at
        # START_SIGMA. The robot's own outputs start at zero.
        for layer in (self.fc[-1], self.robot_skip, self.robot_drift, self.robot_field):
            if layer is not None:
                nn.init.zeros_(layer.weight)
        with torch.no_grad():
            self.fc[-1].bias.zero_()
            if config.noise == "grid":
                self.fc[-1].bias[0] = math.log(config.candidates - 1.0)
            else:
                self.fc[-1].bias[2] = math.log(math.expm1(START_SIGMA - MIN_SIGMA))

    def forward(
        self,
        scenes: torch.Tensor,
        robot_onehot: torch.Tensor,
        pixel_uv: torch.Tensor,
        age: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """Log-probabilities (B, K) of the candidate patch the grasp was really executed in; `age`
        (B,), ModelConfig.age of each grasp, is needed by a model with a drift term."""
        if self.robot_drift is not None and age is None:
            raise LearnerError("this noise network has a drift term: give each grasp's age")
        x = torch.cat([self.scene_norm(self.scene(scenes)), robot_onehot, pixel_uv], dim=1)
        out = self.fc(x)
        if self.n_robots:
            out = out + self.robot_skip(robot_onehot)
            if self.robot_drift is not None:
                out = out + self.robot_drift(robot_onehot * age[:, None])
            if self.robot_field is not None:
                centred = pixel_uv - 0.5  # pixels come as shares of the image's side
                out = out + self.robot_field((robot_onehot[:, :, None] * centred[:, None, :]).flatten(1))
        if self.config.noise == "grid":
            return torch.log_softmax(out, dim=1)
        return gaussian_log_weights(out[:, :2], MIN_SIGMA + nn.functional.softplus(out[:, 2]), self.nodes)


def gaussian_log_weights(mean: torch.Tensor, sigma: torch.Tensor, nodes: torch.Tensor) -> torch.Tensor:
    """log P(z = k): N(mean, sigma^2 I) at each node, normalised over the nodes (the quadrature of
    the marginal over a continuous offset). (B, 2), (B,), (K, 2) -> (B, K)."""
    squared = ((nodes[None] - mean[:, None]) ** 2).sum(dim=2)
    return torch.log_softmax(-squared / (2 * sigma[:, None] ** 2), dim=1)


def _scene_encoder(config: ModelConfig) -> nn.Module:
    if config.backbone == "resnet18":
        from learner.backbones import ResNet18

        return ResNet18(config.pretrained_path)
    # Light on purpose: the scene tells the NMN about camera pose and setting, not fine detail.
    # A 4x4 patchifying stem first: stage 2 cannot share this encoder's work across the 9
    # candidates, and small full-resolution layers cost far more time than their arithmetic.
    return nn.Sequential(
        nn.Conv2d(3, 32, 4, stride=4),
        nn.BatchNorm2d(32),
        nn.ReLU(inplace=True),
        nn.Conv2d(32, SCENE_DIM, 3, stride=2, padding=1),
        nn.BatchNorm2d(SCENE_DIM),
        nn.ReLU(inplace=True),
        nn.AdaptiveAvgPool2d(1),
        nn.Flatten(),
    )


def marginalize(patch_probs: torch.Tensor, noise_probs: torch.Tensor) -> torch.Tensor:
    """sum_k P(g | patch_k, theta) P(z = k | R): (B, K), (B, K) -> (B,)."""
    return (patch_probs * noise_probs).sum(dim=1)


class RobustGrasp(nn.Module):
    """GPN (x) NMN. Patch-Grasp is the same GPN used alone on the noisy patch (candidate 0)."""

    def __init__(self, config: ModelConfig) -> None:
        super().__init__()
        self.config = config
        self.gpn = GraspPredictionNetwork(config)
        self.nmn = NoiseModelNetwork(config)
        # Channels-last weights: the layout CPU convolutions run fastest on (1.6x measured here).
        self.to(memory_format=torch.channels_last)

    def robot_onehot(self, robot_ids: list[str], device: torch.device | None = None) -> torch.Tensor:
        """One-hot rows; a robot unseen in training gets zeros: the shared noise prior."""
        index = {r: i for i, r in enumerate(self.config.robot_ids)}
        out = torch.zeros(len(robot_ids), len(index), device=device)
        for row, rid in enumerate(robot_ids):
            if rid in index:
                out[row, index[rid]] = 1.0
        return out
