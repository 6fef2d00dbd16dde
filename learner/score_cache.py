"""A model's grasp scores remembered per scene, for policies judged on the same scenes.

The experiments run one model as several policies (without run-time correction, and with it under
one rule or another) on the very same scenes. What a scene's grasps score (`GraspPlanner.score`)
depends on the model, the image, its object boxes and the planner's grid, never on the policy,
and it is most of what a learned policy's trial costs: the policies of one model share one cache
and the model judges each scene once. An agent has no use for one: each image it sees is new.
"""

from __future__ import annotations

import hashlib
from collections import OrderedDict
from collections.abc import Sequence
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from learner.networks import RobustGrasp

Box = tuple[float, float, float, float]
Scores = tuple[np.ndarray, np.ndarray]  # centres (N, 2), success probabilities (N, 18)


class ScoreCache:
    """The scores of the last `size` scenes one model judged, by what the planner was given."""

    def __init__(self, model: RobustGrasp, size: int = 1024) -> None:
        self.model = model
        self.size = size
        self.hits = 0
        self.misses = 0
        self._entries: OrderedDict[bytes, Scores] = OrderedDict()

    @staticmethod
    def key(rgb: np.ndarray, boxes: Sequence[Box], depth: np.ndarray | None, step: float) -> bytes:
        """What the scores depend on besides the model, as a digest: the pixels, depth, boxes, grid."""
        digest = hashlib.blake2b(digest_size=16)
        digest.update(repr((rgb.shape, rgb.dtype.str, [tuple(b) for b in boxes], step)).encode())
        digest.update(np.ascontiguousarray(rgb).tobytes())
        if depth is not None:
            digest.update(repr((depth.shape, depth.dtype.str)).encode())
            digest.update(np.ascontiguousarray(depth).tobytes())
        return digest.digest()

    def get(self, key: bytes) -> Scores | None:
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
