"""The experiment's figures: NMN correction fields (the paper's figure 4) and reliability diagrams."""

from __future__ import annotations

import itertools
from pathlib import Path

import cv2
import numpy as np

from learner.data import EpisodeRecord, load_rgb
from learner.inference import GraspPlanner
from learner.metrics import reliability
from learner.networks import RobustGrasp


def draw_fields(model: RobustGrasp, test: list[EpisodeRecord], blobs: Path, out: Path) -> None:
    """Per robot, predicted corrections (blue) beside true offsets (orange), both x2."""
    panels = []
    policy = GraspPlanner(model)
    for robot in sorted({r.robot_id for r in test}):
        mine = [r for r in test if r.robot_id == robot and r.executed_u is not None]
        if not mine:
            continue
        rgb = load_rgb(blobs, mine[0].image_sha256)
        h, w = rgb.shape[:2]
        us, vs = np.meshgrid(np.linspace(w * 0.1, w * 0.9, 6), np.linspace(h * 0.1, h * 0.9, 6))
        pts = np.stack([us.ravel(), vs.ravel()], 1)
        shifts = policy.expected_shift(rgb, pts, robot)
        scale = 4
        big = cv2.resize(
            cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR), (w * scale, h * scale), interpolation=cv2.INTER_NEAREST
        )
        pred, true = big.copy(), big.copy()
        for (u, v), (du, dv) in zip(pts, shifts, strict=True):
            cv2.arrowedLine(
                pred,
                (int(u * scale), int(v * scale)),
                (int((u + 2 * du) * scale), int((v + 2 * dv) * scale)),
                (255, 140, 60),
                2,
                tipLength=0.3,
            )
        for r in mine[:40]:
            cv2.arrowedLine(
                true,
                (int(r.u * scale), int(r.v * scale)),
                (
                    int((r.u + 2 * (r.executed_u - r.u)) * scale),
                    int((r.v + 2 * (r.executed_v - r.v)) * scale),
                ),
                (30, 170, 250),
                2,
                tipLength=0.3,
            )
        panel = np.hstack([pred, true])
        cv2.putText(
            panel,
            f"{robot}: NMN predicted | true (x2)",
            (8, 24),
            cv2.FONT_HERSHEY_SIMPLEX,
            0.7,
            (255, 255, 255),
            2,
        )
        panels.append(panel)
    if panels:
        out.parent.mkdir(parents=True, exist_ok=True)
        cv2.imwrite(str(out), np.vstack(panels))


COLOURS = ((200, 90, 30), (40, 140, 240), (60, 170, 60), (160, 60, 170))  # BGR


def draw_reliability(
    curves: dict[str, tuple[np.ndarray, np.ndarray]], out: Path, title: str, size: int = 420
) -> None:
    """Observed success rate against predicted probability per bin, one line per model; the
    diagonal is perfect calibration, marker area grows with the bin's count."""
    margin = 50
    img = np.full((size + 2 * margin, size + 2 * margin + 190, 3), 255, np.uint8)

    def to_px(x: float, y: float) -> tuple[int, int]:
        return int(margin + x * size), int(margin + (1 - y) * size)

    cv2.rectangle(img, to_px(0, 1), to_px(1, 0), (0, 0, 0), 1)
    cv2.line(img, to_px(0, 0), to_px(1, 1), (150, 150, 150), 1)
    for t in (0.0, 0.25, 0.5, 0.75, 1.0):
        cv2.putText(
            img,
            f"{t:.2f}",
            (to_px(t, 0)[0] - 14, size + margin + 18),
            cv2.FONT_HERSHEY_SIMPLEX,
            0.4,
            (0, 0, 0),
            1,
        )
        cv2.putText(img, f"{t:.2f}", (8, to_px(0, t)[1] + 4), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (0, 0, 0), 1)
    cv2.putText(
        img,
        "predicted probability",
        (margin + size // 2 - 70, size + margin + 40),
        cv2.FONT_HERSHEY_SIMPLEX,
        0.45,
        (0, 0, 0),
        1,
    )
    cv2.putText(img, title, (margin, 30), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (0, 0, 0), 1)
    for k, (name, (p, y)) in enumerate(curves.items()):
        colour = COLOURS[k % len(COLOURS)]
        pts = [(to_px(mp, rate), c) for mp, rate, c in reliability(p, y)]
        for (a, _), (b, _) in itertools.pairwise(pts):
            cv2.line(img, a, b, colour, 2)
        for pt, c in pts:
            cv2.circle(img, pt, max(2, int(np.sqrt(c) / 2)), colour, -1)
        cv2.putText(
            img, name, (size + margin + 12, margin + 20 + 22 * k), cv2.FONT_HERSHEY_SIMPLEX, 0.45, colour, 1
        )
    cv2.putText(
        img, "observed", (size + margin + 12, size + margin - 10), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (0, 0, 0), 1
    )
    out.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(out), img)
