"""Episodes for training: a plain folder export, split by home and robot, streamed from disk.

A folder export is `episodes.jsonl` (one record per line) beside `blobs/<aa>/<sha256>` PNG images
(the coordinator's blob store has the same layout, so it can be read in place). Each image is
decoded once per training run into a memory-mapped crop cache; nothing holds them all in memory.
"""

from __future__ import annotations

import copy
import json
from collections.abc import Iterable, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path

import cv2
import numpy as np
import torch

from learner import augment
from learner.angles import angle_of_bin
from learner.config import ModelConfig
from learner.errors import DatasetError
from learner.grasp_image import GraspImage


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
    time: float = 0.0  # the fleet clock when the grasp was made
    # Simulator ground truth (never a training input): the patch the grasp really went to.
    true_patch: int | None = None
    executed_u: float | None = None
    executed_v: float | None = None
    # The depth image (16-bit PNG, millimetres), where the robot sent one.
    depth_sha256: str | None = None
    # Pixels a diagnostic moves the grasp's patches by from where they are cut for the commanded
    # grasp (to where a simulator says it went): an error on the floor, applied after the patch is
    # centred, which for floor patches is not the same as commanding the grasp elsewhere. Zero for
    # every episode a robot sends.
    patch_du: float = 0.0
    patch_dv: float = 0.0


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


def split(
    records: Sequence[EpisodeRecord],
    *,
    held_out_homes: Iterable[str] = (),
    held_out_robots: Iterable[str] = (),
) -> tuple[list[EpisodeRecord], list[EpisodeRecord]]:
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


def load_depth(blob_root: Path, sha256: str) -> np.ndarray:
    """HxW float32 metres from the 16-bit millimetre PNG an episode carries."""
    path = image_path(blob_root, sha256)
    mm = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if mm is None or mm.dtype != np.uint16 or mm.ndim != 2:
        raise DatasetError(f"depth image {sha256[:12]} missing or not a 16-bit PNG at {path}")
    return mm.astype(np.float32) / 1000.0


def to_tensor(image: np.ndarray) -> torch.Tensor:
    """HxWx3 uint8 -> 3xHxW float in [-0.5, 0.5]."""
    return torch.from_numpy(np.ascontiguousarray(image.transpose(2, 0, 1))).float().div_(255.0).sub_(0.5)


class CropCache:
    """Every episode decoded once, into what training reads: the canonical patches of its 9
    candidates (learner/patches.py) and the downsized scene, in memory-mapped files under `folder`.

    Epochs then slice small arrays instead of decoding PNG files again; memory stays bounded by the
    page cache, not the dataset. `batch` turns rows into tensors, augmented on request.
    """

    def __init__(
        self,
        records: Sequence[EpisodeRecord],
        blob_root: Path,
        config: ModelConfig,
        folder: Path,
        *,
        threads: int = 4,
    ) -> None:
        self.records = list(records)
        self.config = config
        n = len(self.records)
        size = config.patch_size
        folder = Path(folder)
        folder.mkdir(parents=True, exist_ok=True)
        self.patches = np.lib.format.open_memmap(
            folder / "patches.npy",
            mode="w+",
            dtype=np.uint8,
            shape=(max(n, 1), config.candidates, size, size, config.channels),
        )
        self.scenes = np.lib.format.open_memmap(
            folder / "scenes.npy",
            mode="w+",
            dtype=np.uint8,
            shape=(max(n, 1), config.scene_size, config.scene_size, 3),
        )
        self._index_robots(config)
        self.uv = np.array(
            [(r.u / r.image_width, r.v / r.image_height) for r in self.records], np.float32
        ).reshape(-1, 2)
        self.bins = np.array([r.angle_bin for r in self.records], np.int64)
        self.labels = np.array([float(r.success) for r in self.records], np.float32)
        self.true_patch = np.array(
            [-1 if r.true_patch is None else r.true_patch for r in self.records], np.int64
        )
        if config.depth:
            lacking = [r.episode_id for r in self.records if r.depth_sha256 is None]
            if lacking:
                raise DatasetError(
                    f"{len(lacking)} of {n} episodes have no depth image (e.g. {lacking[0]}), "
                    "and this model judges grasps by depth: train it on RGB-D episodes, or without depth"
                )

        def fill(i: int) -> None:
            r = self.records[i]
            rgb = load_rgb(blob_root, r.image_sha256)
            depth = load_depth(blob_root, r.depth_sha256) if config.depth and r.depth_sha256 else None
            image = GraspImage.of(rgb, depth, config)
            self.patches[i] = image.candidates(r.u, r.v, angle_of_bin(r.angle_bin), (r.patch_du, r.patch_dv))
            self.scenes[i] = cv2.resize(
                rgb, (config.scene_size, config.scene_size), interpolation=cv2.INTER_AREA
            )

        from concurrent.futures import ThreadPoolExecutor

        with ThreadPoolExecutor(threads) as pool:  # cv2 decodes outside the GIL
            list(pool.map(fill, range(n)))

    def _index_robots(self, config: ModelConfig) -> None:
        """What of an episode depends on the model beyond its crops: its robot's one-hot index and
        its age on the model's clock."""
        index = {r: i for i, r in enumerate(config.robot_ids)}
        self.robot = np.array([index.get(r.robot_id, -1) for r in self.records], np.int64)
        self.age = config.age(np.array([r.time for r in self.records], np.float64)).reshape(-1)

    def for_config(self, config: ModelConfig) -> CropCache:
        """The same crops as another model of the same `crop_key` reads them (its robots, its
        clock), sharing the memory-mapped patches and scenes: cut once, judged by many models."""
        if config.crop_key() != self.config.crop_key():
            raise DatasetError("these crops were cut for a model whose patches differ from this one's")
        other = copy.copy(self)
        other.config = config
        other._index_robots(config)
        return other

    def __len__(self) -> int:
        return len(self.records)

    def batch(
        self,
        rows: np.ndarray,
        *,
        patches: str | None = "all",
        pick: np.ndarray | None = None,
        turn: bool = False,
        colour: bool = False,
        rng: np.random.Generator | None = None,
    ) -> dict[str, torch.Tensor]:
        """Rows as tensors, with "patches" (B, 9, C, P, P) of all candidates, or (B, C, P, P) of
        one: the commanded one (`patches="commanded"`), or each row's candidate `pick[row]`
        (`patches="picked"`; `pick` holds one index per row of the cache); or none; optionally
        augmented (learner/augment.py)."""
        if (patches == "picked") != (pick is not None):
            raise ValueError('a pick of candidates goes with patches="picked", and only with it')
        rows = np.sort(rows)  # memmap reads in file order
        out: dict[str, torch.Tensor] = {}
        if patches is not None:
            if patches == "all":
                chosen = self.patches[rows]
            elif patches == "commanded":
                chosen = self.patches[rows, 0]
            elif patches == "picked":
                chosen = self.patches[rows, pick[rows]]
            else:
                raise ValueError(f'patches is "all", "commanded", "picked" or None, not {patches!r}')
            rng = rng or np.random.default_rng()
            if turn:
                chosen = augment.turn_half(chosen, rng)
            out["patches"] = to_batch(chosen)
            if colour:
                out["patches"] = augment.jitter_colour(out["patches"], rng)
        return out | {
            "scene": to_batch(self.scenes[rows]),
            "robot": torch.from_numpy(self.robot[rows]),
            "uv": torch.from_numpy(self.uv[rows]),
            "age": torch.from_numpy(self.age[rows]),
            "bin": torch.from_numpy(self.bins[rows]),
            "label": torch.from_numpy(self.labels[rows]),
            "true_patch": torch.from_numpy(self.true_patch[rows]),
            "rows": torch.from_numpy(rows),
        }


def to_batch(images: np.ndarray) -> torch.Tensor:
    """(..., H, W, C) uint8 -> (..., C, H, W) float in [-0.5, 0.5], channels-last in memory.

    Channels-last is the layout the CPU convolutions run fastest on (1.6x here), and it is what
    the HWC images already are, so the permute copies nothing.
    """
    t = torch.from_numpy(np.ascontiguousarray(images))
    return t.movedim(-1, -3).float().div_(255.0).sub_(0.5)
