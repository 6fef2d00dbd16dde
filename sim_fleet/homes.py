"""Homes: each its own floor, light, camera pose, clutter and objects, reproducible from (id, seed).

A "lab" home is the plain, uniform setting of a lab dataset: grey floor, light from above, the
same camera pose, no clutter. Objects come from pybullet_data's `random_urdfs`; ids ending in 0
are novel test objects and appear only in homes made with `novel_objects=True`.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass

import numpy as np

N_RANDOM_URDFS = 1000
FLOOR_PATTERNS = ("plain", "wood", "tiles", "carpet", "stripes")


def is_novel_object(object_id: int) -> bool:
    return object_id % 10 == 0


@dataclass(frozen=True)
class HomeSpec:
    home_id: str
    kind: str  # "home" or "lab"
    floor_rgb: tuple[float, float, float]
    floor_pattern: str
    pattern_scale: float  # texture repeats per metre
    light_direction: tuple[float, float, float]
    light_color: tuple[float, float, float]
    light_ambient: float
    light_diffuse: float
    camera_height_m: float
    camera_tilt_deg: float  # from straight down
    clutter: tuple[tuple[float, float, float, float, float, float, float], ...]  # x, y, w, h, r, g, b
    object_ids: tuple[int, ...]
    object_scale: float

    @property
    def seed_material(self) -> int:
        return _stable_int(self.home_id)


def _stable_int(text: str) -> int:
    return int.from_bytes(hashlib.sha256(text.encode()).digest()[:8], "little")


def make_home(
    home_id: str, seed: int = 0, *, kind: str = "home", novel_objects: bool = False, n_objects: int = 16
) -> HomeSpec:
    """The home `home_id`: the same (id, seed, kind, novel_objects) always gives the same home."""
    rng = np.random.default_rng([_stable_int(home_id), seed, int(novel_objects)])
    pool = [i for i in range(N_RANDOM_URDFS) if is_novel_object(i) == novel_objects]
    objects = tuple(int(i) for i in rng.choice(pool, size=n_objects, replace=False))
    if kind == "lab":
        return HomeSpec(
            home_id=home_id,
            kind="lab",
            floor_rgb=(0.62, 0.62, 0.64),
            floor_pattern="plain",
            pattern_scale=1.0,
            light_direction=(0.0, 0.0, 1.0),
            light_color=(1.0, 1.0, 1.0),
            light_ambient=0.6,
            light_diffuse=0.5,
            camera_height_m=0.9,
            camera_tilt_deg=10.0,
            clutter=(),
            object_ids=objects,
            object_scale=0.8,
        )
    if kind != "home":
        raise ValueError(f"home kind must be 'home' or 'lab', not {kind!r}")
    hue = rng.uniform(0.15, 0.85, 3)
    warmth = rng.uniform(-0.15, 0.15)
    n_clutter = int(rng.integers(2, 7))
    clutter = tuple(
        (
            float(rng.uniform(-0.22, 0.22)),
            float(rng.uniform(-0.22, 0.22)),
            float(rng.uniform(0.04, 0.16)),
            float(rng.uniform(0.04, 0.16)),
            *map(float, rng.uniform(0.05, 0.95, 3)),
        )
        for _ in range(n_clutter)
    )
    elevation = rng.uniform(0.35, 1.0)
    azimuth = rng.uniform(0, 2 * np.pi)
    return HomeSpec(
        home_id=home_id,
        kind="home",
        floor_rgb=tuple(float(x) for x in hue),
        floor_pattern=str(rng.choice(FLOOR_PATTERNS)),
        pattern_scale=float(rng.uniform(3.0, 12.0)),
        light_direction=(
            float(np.cos(azimuth) * (1 - elevation)),
            float(np.sin(azimuth) * (1 - elevation)),
            float(elevation),
        ),
        light_color=(float(1.0 + warmth), 1.0, float(1.0 - warmth)),
        light_ambient=float(rng.uniform(0.35, 0.75)),
        light_diffuse=float(rng.uniform(0.3, 0.8)),
        camera_height_m=float(rng.uniform(0.75, 1.05)),
        camera_tilt_deg=float(rng.uniform(0.0, 25.0)),
        clutter=clutter,
        object_ids=objects,
        object_scale=float(rng.uniform(0.7, 0.9)),
    )


def floor_texture(spec: HomeSpec, size: int = 256) -> np.ndarray:
    """An RGB uint8 texture for the floor of `spec` (one tile; the floor repeats it)."""
    rng = np.random.default_rng(spec.seed_material)
    base = np.array(spec.floor_rgb) * 255
    yy, xx = np.mgrid[0:size, 0:size] / size
    if spec.floor_pattern == "wood":
        grain = 0.5 + 0.5 * np.sin(2 * np.pi * (8 * yy + 0.6 * np.sin(6 * xx)))
        shade = 0.75 + 0.25 * grain
    elif spec.floor_pattern == "tiles":
        shade = np.where(((xx * 4).astype(int) + (yy * 4).astype(int)) % 2 == 0, 1.0, 0.72)
        grout = (np.mod(xx * 4, 1.0) < 0.04) | (np.mod(yy * 4, 1.0) < 0.04)
        shade = np.where(grout, 0.45, shade)
    elif spec.floor_pattern == "carpet":
        shade = 0.8 + 0.2 * rng.random((size, size))
    elif spec.floor_pattern == "stripes":
        shade = np.where(np.mod(xx * 6, 1.0) < 0.5, 1.0, 0.78)
    else:
        shade = np.ones((size, size))
    return np.clip(base[None, None, :] * shade[..., None], 0, 255).astype(np.uint8)
