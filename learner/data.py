"""Episodes for training: a plain folder export, split by home and robot, streamed from disk.

A folder export is `episodes.jsonl` (one record per line) beside `blobs/<aa>/<sha256>` PNG images
(the coordinator's blob store has the same layout, so it can be read in place). Images are decoded
when a sample is drawn, never all held in memory.
"""

from __future__ import annotations

import json
from collections.abc import Iterable, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path

import cv2
import numpy as np
import torch
from torch.utils.data import Dataset

from learner.angles import N_BINS, rotated_bin
from learner.config import ModelConfig
from learner.errors import DatasetError
from learner.patches import crop, region


@dataclass(frozen=True)
class EpisodeRecord:
    episode_id: str
    robot_id: str
    home_id: str
    image_sha256: str
    image_width: int
    image_height: int
    u: float
    v: float
    angle_bin: int
    success: bool
    # Simulator ground truth (never a training input): the patch the grasp really went to.
    true_patch: int | None = None
    executed_u: float | None = None
    executed_v: float | None = None


def write_records(path: Path, records: Iterable[EpisodeRecord]) -> int:
    n = 0
    with open(path, "w") as f:
        for r in records:
            f.write(json.dumps(asdict(r)) + "\n")
            n += 1
    return n


def read_records(path: Path) -> list[EpisodeRecord]:
    path = Path(path)
    if path.is_dir():
        path = path / "episodes.jsonl"
    if not path.exists():
        raise DatasetError(f"no episode index at {path}")
    with open(path) as f:
        return [EpisodeRecord(**json.loads(line)) for line in f if line.strip()]


def split(records: Sequence[EpisodeRecord], *, held_out_homes: Iterable[str] = (), held_out_robots: Iterable[str] = ()) -> tuple[list[EpisodeRecord], list[EpisodeRecord]]:
    """(train, held out): every episode of a held-out home or robot is held out, so they stay unseen."""
    homes, robots = set(held_out_homes), set(held_out_robots)
    test = [r for r in records if r.home_id in homes or r.robot_id in robots]
    train = [r for r in records if not (r.home_id in homes or r.robot_id in robots)]
    return train, test


def image_path(blob_root: Path, sha256: str) -> Path:
    return Path(blob_root) / sha256[:2] / sha256


def load_rgb(blob_root: Path, sha256: str) -> np.ndarray:
    path = image_path(blob_root, sha256)
    bgr = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if bgr is None:
        raise DatasetError(f"image {sha256[:12]} missing or unreadable at {path}")
    return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)


def to_tensor(image: np.ndarray) -> torch.Tensor:
    """HxWx3 uint8 -> 3xHxW float in [-0.5, 0.5]."""
    return torch.from_numpy(np.ascontiguousarray(image.transpose(2, 0, 1))).float().div_(255.0).sub_(0.5)


class GraspDataset(Dataset):
    """Samples for both stages: the 9-patch region, the scene, robot, pixel, angle bin, label.

    With `rotate`, the region is turned about the grasp by a random multiple of 10 degrees and
    the angle bin shifted to match (the paper's augmentation); use it for the GPN stage only,
    since turning the image also turns the robot's noise.
    """

    def __init__(self, records: Sequence[EpisodeRecord], blob_root: Path, config: ModelConfig, *, rotate: bool = False, seed: int = 0) -> None:
        self.records = list(records)
        self.blob_root = Path(blob_root)
        self.config = config
        self.rotate = rotate
        self.rng = np.random.default_rng(seed)
        self.robot_index = {r: i for i, r in enumerate(config.robot_ids)}

    def __len__(self) -> int:
        return len(self.records)

    def __getitem__(self, i: int) -> dict[str, torch.Tensor]:
        rec = self.records[i]
        rgb = load_rgb(self.blob_root, rec.image_sha256)
        c = self.config
        angle_bin = rec.angle_bin
        if self.rotate:
            steps = int(self.rng.integers(N_BINS))
            big = crop(rgb, rec.u, rec.v, int(np.ceil(c.region_size * 1.5)))
            centre = (big.shape[1] / 2, big.shape[0] / 2)
            # cv2 turns counter-clockwise on screen for a positive angle; our angles run from +u
            # towards +v (clockwise on screen), so turning the image by -10*steps adds `steps` bins.
            turned = cv2.warpAffine(big, cv2.getRotationMatrix2D(centre, -10.0 * steps, 1.0), (big.shape[1], big.shape[0]), borderMode=cv2.BORDER_REPLICATE)
            reg = crop(turned, centre[0], centre[1], c.region_size)
            angle_bin = rotated_bin(angle_bin, steps)
        else:
            reg = region(rgb, rec.u, rec.v, c.patch_size, c.spacing)
        scene = cv2.resize(rgb, (c.scene_size, c.scene_size), interpolation=cv2.INTER_AREA)
        return {
            "region": to_tensor(reg),
            "scene": to_tensor(scene),
            "robot": torch.tensor(self.robot_index.get(rec.robot_id, -1)),
            "uv": torch.tensor([rec.u / rec.image_width, rec.v / rec.image_height], dtype=torch.float32),
            "bin": torch.tensor(angle_bin),
            "label": torch.tensor(float(rec.success)),
            "true_patch": torch.tensor(-1 if rec.true_patch is None else rec.true_patch),
        }
