"""A model's grasp scores remembered per scene, for policies judged on the same scenes.

The experiments run one model as several policies (without run-time correction, and with it under
one rule or another) on the very same scenes. What a scene's grasps score (`GraspPlanner.score`)
depends on the model, the image, its object boxes and the planner's grid, never on the policy,
and it is most of what a learned policy's trial costs: the policies of one model share one cache
and the model judges each scene once (the live trials' scenes are the same to the byte whatever
the grasps before them did: sim_fleet's new_scene). An agent has no use for one: each image it
sees is new.
"""

from __future__ import annotations

import hashlib
from collections import OrderedDict
from collections.abc import Sequence
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from learner.networks import RobustGrasp

Box = tuple[float, float, float, float]  # an object's box in the image: u0, v0, u1, v1 (pixels)
Scores = tuple[np.ndarray, np.ndarray]  # centres (N, 2), success probabilities (N, 18)


class ScoreCache:
    """The scores of the last `size` scenes one model judged, by what the planner was given.

    The model must stay as it is while the cache lives: a model trained or calibrated further is
    another model (learner/calibrate.py works on a copy) and gets a cache of its own."""

    def __init__(self, model: RobustGrasp, size: int = 1024) -> None:
        self.model = model
        self.size = size
        self.hits = 0
        self.misses = 0
        self._entries: OrderedDict[bytes, Scores] = OrderedDict()

    def key(self, rgb: np.ndarray, boxes: Sequence[Box], depth: np.ndarray | None, step: float) -> bytes:
        """What the scores depend on besides the model, as a digest: the pixels, the boxes, the
        grid's step, and the depth image where the model judges by it (the others ignore it)."""
        digest = hashlib.blake2b(digest_size=16)
        digest.update(repr((rgb.shape, rgb.dtype.str, [tuple(b) for b in boxes], step)).encode())
        digest.update(np.ascontiguousarray(rgb).tobytes())
        if depth is not None and self.model.config.depth:
            digest.update(repr((depth.shape, depth.dtype.str)).encode())
            digest.update(np.ascontiguousarray(depth).tobytes())
        return digest.digest()

    def get(self, key: bytes) -> Scores | None:
        """The scores remembered under `key` (now the newest), or None; counted either way."""
        found = self._entries.get(key)
        if found is None:
            self.misses += 1
            return None
        self.hits += 1
        self._entries.move_to_end(key)
        return found

    def put(self, key: bytes, scores: Scores) -> Scores:
        """Remember `scores` (made read-only: every policy reads the same arrays); returns them."""
        for array in scores:
            array.setflags(write=False)
        self._entries[key] = scores
        self._entries.move_to_end(key)
        while len(self._entries) > self.size:
            self._entries.popitem(last=False)
        return scores

    def __len__(self) -> int:
        return len(self._entries)
