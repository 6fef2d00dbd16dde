"""Do a robot's outcomes reveal its shift? The log-likelihood of its held-out outcomes under each
constant shift, judged by a GPN trained on the executed patches (the simulator's ground truth).

    .venv/bin/python docs/tilt/shift_likelihood.py STORE [--seed 2] [--robots r1,r3,r5,r6]
        [--commanded | --recut 'r5=+7.3,+0.1 ...'] [--view-channel] [--parallax-channel] [--floor-patches]

With --recut the GPN is trained on the commanded patches moved by the shifts a noise model gave
each robot: one step of alternating GPN and noise model, which should move the likeliest shifts
towards the truth if alternating helps.

With --commanded the GPN is trained on the commanded patches instead (Patch-Grasp: what a
fleet without ground truth has), which says whether the outcomes reveal the shift to a model
that never saw where the grasps went.

STORE is the store of a medium-scale `fleet experiment paper --depth` run (its work dir's
seed-N/store). The GPN is trained as the experiment's learnability row is (Home training split,
executed patches, depth measured from the grasp point), so it knows where grasps really went.
For each robot, each of its held-out grasps is judged at its commanded pixel moved by a shift s,
and the outcomes' mean log-likelihood is reported over a grid of s (1 px apart): where it peaks,
against the robot's true mean shift, and how much lower it is at the true shift and at none.
A shift the outcomes reveal has its peak near the truth; one they do not has a flat ridge.
"""

from __future__ import annotations

import argparse
import dataclasses
import time
from pathlib import Path

import numpy as np
import torch

from fleet.experiments.collection import store_records
from fleet.experiments.paper import PaperConfig, _first, _held_out, executed, training_of
from learner.angles import angle_of_bin
from learner.config import ModelConfig
from learner.data import load_depth, load_rgb, to_batch
from learner.grasp_image import GraspImage
from learner.train import train
from sim_fleet.camera import FOV_DEG

# Pixels, along u and along v: one candidate spacing either way, and 2 px more on the + side,
# where seed 2's largest true shift lies (r4, +9.7 px in u).
SHIFTS = np.arange(-8, 11)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("store", type=Path)
    ap.add_argument("--seed", type=int, default=2)
    ap.add_argument("--robots", default="r1,r3,r5,r6")
    ap.add_argument("--view-channel", action="store_true", help="the GPN has the view channel too")
    ap.add_argument("--parallax-channel", action="store_true", help="the GPN has the parallax channel too")
    ap.add_argument(
        "--floor-patches", action="store_true", help="the GPN's patches show what the jaws meet on the floor"
    )
    ap.add_argument(
        "--recut",
        default="",
        help=(
            "train the GPN on the commanded patches moved by each robot's shift as a noise model "
            "predicted it, e.g. 'r5=+7.3,+0.1 r6=+8.0,+0.3' (one step of alternating the two)"
        ),
    )
    ap.add_argument(
        "--commanded",
        action="store_true",
        help="train the GPN on the commanded patches (Patch-Grasp: no ground truth) instead",
    )
    args = ap.parse_args()
    torch.set_num_threads(1)
    config = PaperConfig.at_scale("medium", seed=args.seed, depth=True)
    recs, blobs = store_records(args.store)
    home = [r for r in recs if r.home_id.startswith("home-")]
    train_set = [r for r in home if not _held_out(r, config.held_out_share)]
    test_set = [r for r in home if _held_out(r, config.held_out_share)]
    train_set = _first(train_set, min(len(train_set), config.episodes))
    model_config = ModelConfig(
        robot_ids=sorted({r.robot_id for r in train_set}),
        depth=True,
        view_channel=args.view_channel,
        parallax_channel=args.parallax_channel,
        floor_patches=args.floor_patches,
        camera_fov_deg=FOV_DEG if args.parallax_channel or args.floor_patches else None,
    )
    t = time.time()
    shifts = {k: tuple(map(float, v.split(","))) for k, v in (x.split("=") for x in args.recut.split())}
    if shifts:
        patches_of = [
            dataclasses.replace(
                r, patch_du=shifts.get(r.robot_id, (0, 0))[0], patch_dv=shifts.get(r.robot_id, (0, 0))[1]
            )
            for r in train_set
        ]
    else:
        patches_of = train_set if args.commanded else executed(train_set)
    model = train(
        patches_of,
        blobs,
        model_config,
        training_of(config, patch_only=True),
    )[0].eval()
    which = "recut" if shifts else "commanded" if args.commanded else "executed"
    print(f"GPN on {len(train_set)} {which} patches trained in {time.time() - t:.0f} s", flush=True)
    c = model.config
    for robot in args.robots.split(","):
        rows = [r for r in test_set if r.robot_id == robot]
        truth = np.mean([(r.executed_u - r.u, r.executed_v - r.v) for r in rows], axis=0)
        loglik = np.zeros((len(SHIFTS), len(SHIFTS)))  # [v, u]
        for r in rows:
            rgb = load_rgb(blobs, r.image_sha256)
            image = GraspImage.of(rgb, load_depth(blobs, r.depth_sha256), c)
            theta = angle_of_bin(r.angle_bin)
            patches = np.stack([image.patch(r.u, r.v, theta, (du, dv)) for dv in SHIFTS for du in SHIFTS])
            with torch.no_grad():
                p = torch.sigmoid(model.gpn(to_batch(patches))).numpy().clip(1e-4, 1 - 1e-4)
            loglik += (np.log(p) if r.success else np.log1p(-p)).reshape(loglik.shape)
        loglik /= len(rows)
        iv, iu = np.unravel_index(loglik.argmax(), loglik.shape)

        print(
            f"{robot}: {len(rows)} held-out grasps; true mean shift ({truth[0]:+.1f}, {truth[1]:+.1f}) px; "
            f"likeliest shift ({SHIFTS[iu]:+d}, {SHIFTS[iv]:+d}) px; mean log-likelihood there "
            f"{loglik[iv, iu]:.4f}, at the truth {_at(loglik, *truth):.4f}, at none {_at(loglik, 0, 0):.4f}",
            flush=True,
        )
        print(
            "  along v at the likeliest u: "
            + " ".join(f"{s:+d}:{x:.3f}" for s, x in zip(SHIFTS, loglik[:, iu], strict=True))
        )
        print(
            "  along u at the likeliest v: "
            + " ".join(f"{s:+d}:{x:.3f}" for s, x in zip(SHIFTS, loglik[iv], strict=True))
        )


def _at(loglik: np.ndarray, u: float, v: float) -> float:
    """The grid's value at the shift nearest (u, v)."""
    return float(loglik[int(np.abs(SHIFTS - v).argmin()), int(np.abs(SHIFTS - u).argmin())])


if __name__ == "__main__":
    main()
