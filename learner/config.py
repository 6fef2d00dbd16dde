"""The model's configuration, saved in every weight manifest so a file fully describes its model."""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

from learner.errors import LearnerError

BACKBONES = ("small", "resnet18")
NOISE_HEADS = ("grid", "gaussian")
DEPTH_REFERENCES = ("point", "floor")


@dataclass(kw_only=True)
class ModelConfig:
    # small (a fast fully convolutional CNN, for CPU-scale fleets) or resnet18 (the paper's).
    backbone: str = "small"
    # Side of the grasp patch in pixels; default: the backbone's own (small 32, resnet18 224, the
    # paper's).
    patch_size: int | None = None
    # Pixels between the centres of neighbouring candidate patches.
    spacing: int = 8
    # Side of the grid of candidate patches (odd): 3, the paper's 9 candidates; 5 (with spacing 4)
    # resolves errors below the paper's spacing, or (with spacing 8) reaches beyond one spacing.
    grid: int = 3
    # The noise network's distribution of a robot's execution offset: grid (the paper's, a free
    # weight per candidate) or gaussian (a continuous 2-D offset, its mean and spread, integrated
    # over the candidates as quadrature nodes, so that its mean can fall between them).
    noise: str = "grid"
    # Side the whole scene is resized to for the noise network: it tells the NMN about the
    # setting and camera pose, not fine detail, and its encoder is work that stage 2 cannot share.
    scene_size: int = 32
    # Robots the noise network knows, in one-hot order; others get the shared prior.
    robot_ids: list[str] = field(default_factory=list)
    # Hidden widths of the noise network's fully connected layers (three layers in all).
    nmn_hidden: tuple[int, int] = (256, 128)
    # Share of training samples whose robot id is hidden, so the zero one-hot learns the shared prior.
    robot_dropout: float = 0.1
    # Judge a grasp by the depth image too (a fourth patch channel, learner/patches.py), not by
    # RGB alone as the paper does. The robots' RGB-D cameras are noisy in sunlit homes, and the
    # simulator's depth is noisy the same way; training and inference see the same sensor.
    depth: bool = False
    # What a depth model's fourth channel is measured from (learner/patches.py): point (millimetres
    # nearer the camera than the grasp point) or floor (height above the image's fitted floor
    # plane, which leaves no trace of the camera's tilt). Measured in the medium experiment, seed 0:
    # floor ranks the unseen homes' grasps better and stops the NMN giving an accurate robot a
    # shift, point chooses better grasps live (docs/learning.md, section 14).
    depth_reference: str = "point"
    # The noise network also takes when a grasp was made, so that a robot's error can change over
    # its life (a camera mount that sags, a gripper that wears): each robot gets a drift weight per
    # output, multiplied by the grasp's age (`age`) on the fleet clock. A drift with grasps made is
    # followed as well while a robot grasps at a steady rate. Without it one distribution is
    # fitted to a robot's whole life (the paper's).
    drift: bool = False
    # The fleet-clock time of age zero (the middle of the training grasps' times, so that a
    # robot's own error and its drift are fitted apart rather than along one another) and the
    # seconds one unit of age spans (the training grasps' time span); set by training
    # (learner/train.py), kept in the manifest.
    drift_origin: float = 0.0
    drift_span_s: float = 0.0
    # The noise network also gives each robot outputs linear in the grasp's pixel (`robot_field`),
    # beside its constant ones (`robot_skip`): a miscalibration's scale and rotation move a grasp
    # further the further it is from the image centre, so its error is a field over the image,
    # which one robot's few hundred outcomes pin down far sooner than the shared layers learn it.
    # Without it a robot's field is left to the shared layers (the paper's).
    pixel_field: bool = False
    # A patch channel that says how far down the image each of the patch's pixels lies from the
    # grasp point (`view_code`, learner/patches.py). A turned patch keeps no sense of the image's
    # up, and under a tilted camera up and down differ: an object's near side shows below its top,
    # and the floor right behind it is hidden, so grasps just below an object's silhouette close on
    # it and grasps just above it reach the floor beyond (docs/learning.md, section 19). Without it
    # a GPN cannot tell the two apart by position (only by appearance or the depth's gradient), and
    # the noise network takes the difference for the robot's error. Measured on medium stores: it
    # took an accurate robot's 2.4-px shift away (seed 2, the paper's grid; not on the 5x5), left
    # seed 2's biased robots' errors and made seed 1's worse (section 20), so it is off by default.
    view_channel: bool = False
    # A patch channel like the view channel, but pointed at the camera's nadir (the point straight
    # below it) and scaled by how far a point's height moves its floor in the image there
    # (`parallax_code`, learner/patches.py): the geometry that decides which side of an object
    # hides floor beyond it. It is computed from the floor plane each depth image shows and the
    # camera's field of view (`camera_fov_deg`), so it needs `depth`. For a camera straight above
    # the grasp it is flat, whatever the camera's tilt, which leaves a robot's shift nothing in
    # the GPN to go to there (docs/learning.md, section 21).
    parallax_channel: bool = False
    # Patches cut from the image as the floor below each point shows it (`floor_warp`,
    # learner/floor_frame.py), centred where the jaws close: every point drawn at its place on the
    # floor, the floor hidden behind objects left black. What a patch shows is then what the jaws
    # meet, at any tilt, and a GPN judging it both ways round loses nothing the grasp depends on.
    # Needs `depth` and `camera_fov_deg`; the noise network's candidates are offsets on the floor
    # there, where a robot's error is (docs/learning.md, section 21).
    floor_patches: bool = False
    # The fleet's cameras' vertical field of view (degrees; square pixels, the principal point at
    # the image centre): what the parallax channel and floor patches need besides the depth image.
    # One camera model for the fleet's robots.
    camera_fov_deg: float | None = None
    # ImageNet ResNet-18 weights (.safetensors) from a local file (nothing is downloaded).
    pretrained_path: str | None = None

    def __post_init__(self) -> None:
        if self.backbone not in BACKBONES:
            raise LearnerError(f"backbone must be one of {BACKBONES}, not {self.backbone!r}")
        if self.depth_reference not in DEPTH_REFERENCES:
            raise LearnerError(
                f"depth_reference must be one of {DEPTH_REFERENCES}, not {self.depth_reference!r}"
            )
        if self.noise not in NOISE_HEADS:
            raise LearnerError(f"noise must be one of {NOISE_HEADS}, not {self.noise!r}")
        if self.patch_size is None:
            self.patch_size = 32 if self.backbone == "small" else 224
        if self.spacing < 1:
            raise LearnerError(f"spacing must be a positive number of pixels, not {self.spacing}")
        if self.grid < 3 or self.grid % 2 == 0:
            raise LearnerError(f"the candidate grid's side must be odd and at least 3, not {self.grid}")
        if self.backbone == "small" and self.patch_size < 24:
            raise LearnerError("the small backbone needs patches of at least 24 pixels")
        made_of_depth = (self.parallax_channel, "the parallax channel"), (self.floor_patches, "floor patches")
        for wanted, name in made_of_depth:
            if wanted and not self.depth:
                raise LearnerError(f"{name}: made from the depth image, so the model needs depth")
            if wanted and not (self.camera_fov_deg is not None and 0 < self.camera_fov_deg < 180):
                raise LearnerError(
                    f"{name}: made with the cameras' vertical field of view (camera_fov_deg, degrees "
                    f"between 0 and 180), not {self.camera_fov_deg!r}"
                )
        if self.floor_patches and self.depth_reference != "point":
            # Heights above the floor would be read at the pixel a point lands on, not where it
            # was seen, and come out low by as much as the point moved.
            raise LearnerError(
                "floor patches measure depth from the grasp point: use depth_reference 'point'"
            )
        self.nmn_hidden = tuple(self.nmn_hidden)

    @property
    def channels(self) -> int:
        """Channels of a grasp patch: RGB, then depth when the model judges by it, then the view
        code, then the parallax code."""
        return 3 + int(self.depth) + int(self.view_channel) + int(self.parallax_channel)

    def patch_inputs(self) -> dict[str, Any]:
        """The fields that say what a GPN's patches carry: a network of the same inputs (an
        untrained one beside it, say) is `ModelConfig(**config.patch_inputs(), ...)`."""
        names = (
            "depth",
            "depth_reference",
            "view_channel",
            "parallax_channel",
            "floor_patches",
            "camera_fov_deg",
        )
        return {n: getattr(self, n) for n in names}

    def crop_key(self) -> tuple:
        """What decides the patches and scenes a crop cache holds for this model (learner/data.py):
        two models with the same key read the same crops of an episode, whatever their robots,
        noise head or drift term."""
        return (self.patch_size, self.spacing, self.grid, self.scene_size, *self.patch_inputs().items())

    def age(self, times: np.ndarray) -> np.ndarray:
        """Ages (float32) of grasps made at fleet-clock `times` (s): -0.5 at the oldest training
        grasp, +0.5 at the newest; all 0 for a model without a drift term."""
        times = np.asarray(times, np.float64)
        if not self.drift:
            return np.zeros(times.shape, np.float32)
        if self.drift_span_s <= 0:
            raise LearnerError(
                "a drift model has no clock yet: learner.train.train sets it from its episodes"
            )
        return ((times - self.drift_origin) / self.drift_span_s).astype(np.float32)

    @property
    def trained_until(self) -> float:
        """The fleet-clock time of the newest training grasp: the present, as the model knows it."""
        return self.drift_origin + self.drift_span_s / 2

    @property
    def candidates(self) -> int:
        """How many candidate patches the noise model weighs."""
        return self.grid * self.grid

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["nmn_hidden"] = list(self.nmn_hidden)
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> ModelConfig:
        return cls(**d)
