"""Grasp patches: cut from the scene turned so that the grasp closes along the patch's u axis.

A grasp is a point and an angle. The GPN sees the patch centred at the point and turned by the
angle (its "canonical" patch), so that one network judges every angle: what it learns from a
grasp at 30 degrees serves one at 120 degrees on a turned object. (Measured: with one output per
angle bin on unturned patches, the paper's head, held-out AUC in unseen homes was 0.70 on 16,000
episodes; on turned patches 0.76; docs/learning.md.)

The candidate patches of the noise model are the commanded point (index 0) and its neighbours
on a side x side grid `spacing` pixels apart in the image (the paper's: 3x3, 9 candidates), in
ring order: ring 1 is (+1,0) (+1,+1) (0,+1) (-1,+1) (-1,0) (-1,-1) (0,-1) (+1,-1) in units of
spacing (u right, v down), and each wider ring runs the same way, from +u towards +v. Each
candidate is turned by the grasp's angle about its own centre. The grid is in the image, where
the robot's error is. A finer or wider grid (5x5) expresses errors below one spacing, or beyond
it, that the paper's cannot.

A model may also judge the grasp by depth (`ModelConfig.depth`): its patch then has a fourth
channel, the depth image cut the same way and coded one of two ways (`ModelConfig.depth_reference`,
`depth_code`): as millimetres nearer the camera than the grasp point ("point"), so that the channel
says what shape surrounds the grasp (an edge the jaws would meet, an object narrower than the
opening), not how far the camera is; or as the height above the image's fitted floor plane
("floor", `height_above_floor`), which also leaves out the camera's tilt. (Measured in `fleet
experiment paper --scale medium`, seed 0: a GPN trained on the executed patches of 5,967 Home
grasps ranks the unseen homes' novel objects at AUC 0.799 from RGB and 0.887 from RGB and the
robots' noisy depth measured from the point; docs/learning.md, sections 13 and 14.)

A model may also have a view channel last (`ModelConfig.view_channel`, `view_code`): how far down
the image each patch pixel lies from the centre, turned with the patch, so that a network judging
a turned patch both ways round can still tell the image's up from its down (sections 19 and 20).
And a parallax channel after it (`ModelConfig.parallax_channel`, `parallax_code`): the same, but
pointed at the camera's nadir and as strong as a point's height moves its floor there in the
image, from the floor plane the depth image shows and the camera's field of view (section 21).

Pixel coordinates are continuous: pixel i covers [i, i + 1), so its centre is at i + 0.5.
Angles run from +u towards +v (clockwise on screen, v down).
"""

from __future__ import annotations

import math

import cv2
import numpy as np

from learner.floor_frame import FLOOR_BAND, FloorView, floor_coefficients


def candidate_grid(side: int = 3) -> tuple[tuple[int, int], ...]:
    """The cells (du, dv) of a side x side grid in ring order: the centre, then ring after ring
    outwards, each from +u turning towards +v."""
    if side < 3 or side % 2 == 0:
        raise ValueError(f"the candidate grid's side must be odd and at least 3, not {side}")
    cells = [
        (du, dv) for du in range(-(side // 2), side // 2 + 1) for dv in range(-(side // 2), side // 2 + 1)
    ]

    def ring_then_angle(cell: tuple[int, int]) -> tuple[int, float]:
        du, dv = cell
        return max(abs(du), abs(dv)), math.atan2(dv, du) % (2 * math.pi)

    return tuple(sorted(cells, key=ring_then_angle))


GRID = candidate_grid(3)  # the paper's 9 candidates


def candidate_offsets(spacing: float, side: int = 3) -> np.ndarray:
    """(side^2, 2) offsets (du, dv) in pixels of the candidate centres from the commanded one."""
    return np.array(candidate_grid(side), float) * spacing


def nearest_candidate(offsets_px: np.ndarray, spacing: float, side: int = 3) -> np.ndarray:
    """(N,) index of the candidate whose centre is nearest to each executed offset (N, 2)."""
    centres = candidate_offsets(spacing, side)
    return np.linalg.norm(np.asarray(offsets_px, float)[:, None, :] - centres[None], axis=2).argmin(1)


def canonical_matrix(u: float, v: float, theta_deg: float, size: int) -> np.ndarray:
    """The 2x3 affine map from image to patch pixel indices: (u, v) to the patch centre, the
    direction theta to the patch's +u axis."""
    # cv2 turns counter-clockwise on screen for a positive angle; theta runs clockwise on screen,
    # so turning by +theta brings the direction theta onto +u.
    m = cv2.getRotationMatrix2D((u - 0.5, v - 0.5), theta_deg, 1.0)
    m[:, 2] += ((size - 1) / 2 - (u - 0.5), (size - 1) / 2 - (v - 0.5))
    return m


def canonical_patch(image: np.ndarray, u: float, v: float, theta_deg: float, size: int) -> np.ndarray:
    """The size x size patch of `image` centred at (u, v), turned so theta lies along +u."""
    return cv2.warpAffine(
        image,
        canonical_matrix(u, v, theta_deg, size),
        (size, size),
        flags=cv2.INTER_LINEAR,
        borderMode=cv2.BORDER_REPLICATE,
    )


# The view code's value at the patch centre (`view_code`).
VIEW_ZERO = 128
# The depth code measured from the grasp point: millimetres nearer the camera than the patch's
# centre, this value at the centre; the reference is the median of a window this many pixels
# either side of the centre (a single pixel would carry the sensor's noise into the whole patch).
POINT_ZERO = 128
POINT_WINDOW_HALF = 2
# The depth code measured from the floor: the height above it in thousandths of the camera's own
# height above it (millimetres, for a camera a metre up), the floor reading this value; 0: no
# reading (a missing pixel, or one below the floor, where nothing real lies).
FLOOR_ZERO = 16


def depth_image(depth: np.ndarray, reference: str) -> np.ndarray:
    """What a depth model's patches are cut from, once per image: the depth itself (metres) for
    `reference` "point", its heights above the floor (`height_above_floor`) for "floor"."""
    if reference == "floor":
        return height_above_floor(depth)
    return np.asarray(depth, np.float32)


def depth_code(patch: np.ndarray, reference: str) -> np.ndarray:
    """A canonical patch of `depth_image` (P, P) as uint8, one byte per pixel."""
    if reference == "floor":  # thousandths of the camera's height above the floor; 0: no reading
        code = np.round(np.nan_to_num(patch, nan=-1.0) * 1000.0) + FLOOR_ZERO
    else:  # millimetres nearer the camera than the grasp point (12.7 cm either way)
        c, h = patch.shape[0] // 2, POINT_WINDOW_HALF
        reference_m = float(np.median(patch[c - h : c + h + 1, c - h : c + h + 1]))
        code = np.round((reference_m - patch) * 1000.0) + POINT_ZERO
    return np.clip(code, 0, 255).astype(np.uint8)


def height_above_floor(depth: np.ndarray) -> np.ndarray:
    """HxW: each pixel's height above the floor as a share of the camera's height above it, from
    a depth image (metres along the optical axis); NaN where there is no reading.

    Why not relative to the grasp point: a camera tilted towards the floor sees the floor recede
    towards the top of the image, so a patch's depth relative to its own centre shows where the
    image's top lies however the patch is turned, and a GPN trained on a fleet whose robots mostly
    miss one way learnt to expect the object on that side of the grasp (docs/learning.md, section
    14). Relative to the floor, the tilt is gone: a point at height h on the ray to a floor point
    at depth z_floor lies at depth z_floor (1 - h / H), H the camera's height, so 1 - z / z_floor
    is h / H wherever in the image it is. An option, not the default: in the same experiment the
    learned policy chose worse grasps live from it than from the grasp point (section 14).
    """
    z = np.asarray(depth, np.float64)
    valid = np.isfinite(z) & (z > 0)  # drivers report a missing pixel as 0 or NaN
    inverse = np.full(z.shape, np.nan)
    inverse[valid] = 1.0 / z[valid]
    floor = _floor_plane(inverse)
    if floor is None:
        return np.full(z.shape, np.nan, np.float32)  # too few readings to find a floor in
    share = 1.0 - z * floor
    share[~valid | (share < -FLOOR_BAND)] = np.nan
    return share.astype(np.float32)


def _floor_plane(inverse: np.ndarray) -> np.ndarray | None:
    """HxW inverse depth of the floor, from an image's inverse depths (NaN where missing); None
    where `floor_coefficients` finds no floor."""
    plane = floor_coefficients(inverse)
    if plane is None:
        return None
    h, w = inverse.shape
    vv, uu = np.mgrid[0:h, 0:w]
    return plane[0] * uu + plane[1] * vv + plane[2]


def view_code(theta_deg: float, size: int) -> np.ndarray:
    """(size, size) uint8: how far down the image each pixel of a grasp's canonical patch lies from
    the patch's centre, in shares of the patch's half diagonal (`VIEW_ZERO` at the centre, +-127 at
    the corners' reach), so that a network on the turned patch knows which way the camera looks.

    The same for every candidate of a grasp (they share its angle), and exact at any grasp point,
    since it is computed from the turn, not cut from an image whose edges it could run past.
    """
    turn = canonical_matrix(0.0, 0.0, theta_deg, size)[:, :2]  # image to patch; its inverse is its transpose
    c = (size - 1) / 2
    y, x = np.mgrid[0:size, 0:size] - c
    down = turn[0, 1] * x + turn[1, 1] * y
    return np.clip(np.rint(VIEW_ZERO + 127 * down / (c * math.sqrt(2))), 0, 255).astype(np.uint8)


# The parallax code's full scale: a parallax of this many pixels per share of the camera's height
# (the nadir about two image sides away) reaches +-127 at the patch's corners (`parallax_code`).
PARALLAX_FULL_PX = 256.0


def parallax_code(theta_deg: float, size: int, parallax: np.ndarray | None) -> np.ndarray:
    """(size, size) uint8: how far towards the nadir each pixel of a grasp's canonical patch lies
    from its centre, scaled by the grasp's `FloorView.parallax` (`VIEW_ZERO` at the centre; the
    same everywhere where it is None, a floor not found). The view code pointed at the nadir and
    as strong as a point's height moves its floor there: zero for a camera straight above the
    grasp, whatever the camera's tilt elsewhere, so that a GPN can tell which side of an object
    hides floor beyond it (docs/learning.md, sections 19 and 21).

    Turned with the patch like the view code, so a patch and its half turn carry opposite codes.
    """
    if parallax is None:
        return np.full((size, size), VIEW_ZERO, np.uint8)
    turn = canonical_matrix(0.0, 0.0, theta_deg, size)[:, :2]  # image to patch; its inverse is its transpose
    c = (size - 1) / 2
    y, x = np.mgrid[0:size, 0:size] - c
    right, down = turn[0, 0] * x + turn[1, 0] * y, turn[0, 1] * x + turn[1, 1] * y  # in the image
    towards = parallax[0] * right + parallax[1] * down
    scaled = 127 * towards / (PARALLAX_FULL_PX * c * math.sqrt(2))
    return np.clip(np.rint(VIEW_ZERO + scaled), 0, 255).astype(np.uint8)


def grasp_patch(
    rgb: np.ndarray,
    depth: np.ndarray | None,
    u: float,
    v: float,
    theta_deg: float,
    size: int,
    reference: str = "point",
    view: bool = False,
    *,
    parallax: bool = False,
    floor: FloorView | None = None,
) -> np.ndarray:
    """(size, size, C) canonical patch of a grasp: RGB; then its depth code when the image's
    `depth_image` for `reference` is given; then its `view_code` when `view`; then its
    `parallax_code` when `parallax`, from the image's `floor_view` (flat where it is None)."""
    channels = [canonical_patch(rgb, u, v, theta_deg, size)]
    if depth is not None:
        coded = depth_code(canonical_patch(np.asarray(depth, np.float32), u, v, theta_deg, size), reference)
        channels.append(coded[..., None])
    if view:
        channels.append(view_code(theta_deg, size)[..., None])
    if parallax:
        shift = None if floor is None else floor.parallax(u, v)
        channels.append(parallax_code(theta_deg, size, shift)[..., None])
    return channels[0] if len(channels) == 1 else np.concatenate(channels, axis=2)


def candidate_patches(
    image: np.ndarray,
    u: float,
    v: float,
    theta_deg: float,
    size: int,
    spacing: float,
    side: int = 3,
    depth: np.ndarray | None = None,
    reference: str = "point",
    view: bool = False,
    *,
    parallax: bool = False,
    floor: FloorView | None = None,
) -> np.ndarray:
    """(side^2, size, size, C): the canonical patch of each candidate centre, in candidate order,
    with each candidate's own depth code when the image's `depth_image` is given, the grasp's
    `view_code` when `view`, and each candidate's own `parallax_code` when `parallax`
    (`grasp_patch`)."""
    return np.stack(
        [
            grasp_patch(
                image, depth, u + du, v + dv, theta_deg, size, reference, view, parallax=parallax, floor=floor
            )
            for du, dv in candidate_offsets(spacing, side)
        ]
    )
