"""Few-shot calibration: fit one robot's noise parameters, everything else frozen.

A robot that joins the fleet is unknown to the current model's NMN, which gives it the prior
shared by all robots. Its own error is what its one-hot slot adds: one column of the NMN's first
layer and one of its per-robot logits (`robot_skip`). Calibration gives the robot a slot (a new
one, starting at zero: the shared prior) and fits those two columns alone (and in a model with a
field term the robot's two columns of `robot_field`), by the same marginal likelihood as stage 2
of training, on the robot's own episodes, with the GPN's scores computed once. Nothing another
robot's prediction depends on changes, so a calibrated model is the current model plus one
robot, and it takes seconds rather than a retraining. Run on a recent
window of a known robot's episodes, the same fit follows an error that drifts: it refits the
error's level there. In a model with a drift term the robot's trend (`robot_drift`) stays as
training fitted it over the robot's whole life, and a new robot's stays at none: within one window
every grasp has about the same age, so level and trend cannot be told apart there.
"""

from __future__ import annotations

import copy
import tempfile
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from torch import nn

from learner.config import ModelConfig
from learner.data import CropCache, EpisodeRecord
from learner.errors import LearnerError
from learner.networks import RobustGrasp, marginalize
from learner.patches import candidate_offsets
from learner.train import ROBOT_OWN, gpn_probabilities, robot_onehot


@dataclass(frozen=True)
class Calibration:
    robot_id: str
    episodes: int
    new_robot: bool  # the model did not know the robot before
    loss_before: float
    loss_after: float
    # The NMN's mean predicted execution offset for this robot over its episodes (pixels, u and v).
    shift_px: tuple[float, float]


def with_robot(model: RobustGrasp, robot_id: str) -> RobustGrasp:
    """A copy of `model` whose NMN has a slot for `robot_id`, at the shared prior (zero weights)."""
    if robot_id in model.config.robot_ids:
        return copy.deepcopy(model)
    config = ModelConfig.from_dict(
        model.config.to_dict() | {"robot_ids": [*model.config.robot_ids, robot_id]}
    )
    grown = RobustGrasp(config)
    state = model.state_dict()
    n = len(model.config.robot_ids)
    first = "nmn.fc.0.weight"
    d = state[first].shape[1] - n - 2  # inputs: scene features, one-hot robot, pixel (u, v)
    w = state[first]
    state[first] = torch.cat([w[:, : d + n], torch.zeros(w.shape[0], 1), w[:, d + n :]], dim=1)
    for own in ROBOT_OWN:
        key = f"nmn.{own}.weight"
        if key in state:
            per = grown.state_dict()[key].shape[1] // (n + 1)  # inputs per robot: 2 for its field
            w = state[key]
            state[key] = torch.cat([w[:, : per * n], torch.zeros(w.shape[0], per)], dim=1)
    grown.load_state_dict(state)
    return grown.eval()


def calibrate(
    model: RobustGrasp,
    robot_id: str,
    records: Sequence[EpisodeRecord],
    blob_root: Path,
    *,
    epochs: int = 40,
    lr: float = 0.05,
    batch_size: int = 64,
    seed: int = 0,
) -> tuple[RobustGrasp, Calibration]:
    """Fit `robot_id`'s noise parameters on its `records`; return the calibrated copy of `model`."""
    records = [r for r in records if r.robot_id == robot_id]
    if not records:
        raise LearnerError(f"no episodes of robot {robot_id} to calibrate it on")
    new_robot = robot_id not in model.config.robot_ids
    model = with_robot(model, robot_id)
    torch.manual_seed(seed)
    rng = np.random.default_rng(seed)
    for p in model.parameters():
        p.requires_grad_(False)
    nmn = model.nmn
    column = model.config.robot_ids.index(robot_id)
    n = len(model.config.robot_ids)
    d = nmn.fc[0].weight.shape[1] - n - 2
    params = [nmn.fc[0].weight, nmn.robot_skip.weight]
    masks = [torch.zeros_like(p) for p in params]
    masks[0][:, d + column] = 1.0
    masks[1][:, column] = 1.0
    if nmn.robot_field is not None:
        params.append(nmn.robot_field.weight)
        masks.append(torch.zeros_like(nmn.robot_field.weight))
        masks[-1][:, 2 * column : 2 * column + 2] = 1.0
    hooks = []
    for p, mask in zip(params, masks, strict=True):
        p.requires_grad_(True)
        hooks.append(p.register_hook(lambda grad, mask=mask: grad * mask))
    opt = torch.optim.Adam(params, lr=lr)
    with tempfile.TemporaryDirectory(prefix="fleet-calibrate-") as tmp:
        cache = CropCache(records, blob_root, model.config, Path(tmp))
        probs = gpn_probabilities(model.gpn, cache, "cpu")
        model.eval()  # batch norm on its running statistics: the shared layers stay as they are
        scenes = cache.batch(np.arange(len(cache)), patches=None)

        def loss_of(rows: np.ndarray) -> torch.Tensor:
            noise = nmn(
                scenes["scene"][rows],
                robot_onehot(scenes["robot"][rows], n),
                scenes["uv"][rows],
                scenes["age"][rows],
            ).exp()
            p = marginalize(probs[rows], noise).clamp(1e-6, 1 - 1e-6)
            return nn.functional.binary_cross_entropy(p, scenes["label"][rows])

        everything = np.arange(len(cache))
        with torch.no_grad():
            before = float(loss_of(everything))
        for _ in range(epochs):
            order = rng.permutation(len(cache))
            for start in range(0, len(order), batch_size):
                loss = loss_of(order[start : start + batch_size])
                opt.zero_grad()
                loss.backward()
                opt.step()
        for p, hook in zip(params, hooks, strict=True):
            p.requires_grad_(False)
            hook.remove()
        with torch.no_grad():
            after = float(loss_of(everything))
            onehot = robot_onehot(scenes["robot"], n)
            noise = nmn(scenes["scene"], onehot, scenes["uv"], scenes["age"]).exp().numpy()
    shift = (noise @ candidate_offsets(model.config.spacing, model.config.grid)).mean(0)
    return model, Calibration(
        robot_id, len(records), new_robot, before, after, (float(shift[0]), float(shift[1]))
    )
