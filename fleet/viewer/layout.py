"""Entity paths and the Rerun blueprint of the fleet viewer.

robots/<id>/camera              latest scene image
robots/<id>/camera/grasp        the commanded grasp (green: success, red: failure)
robots/<id>/battery/{base,computer}, robots/<id>/success_rate, robots/<id>/episodes   series
robots/<id>/state               collecting | charging | idle | offline
robots/<id>/nmn/predicted       the NMN's correction field (the paper's figure 4)
robots/<id>/nmn/true            the simulator's true executed offsets, beside it
fleet/homes/<home>/episodes     episodes per home
fleet/models/*                  held-out accuracy and training loss per model
fleet/models/canary             canaries: started, promoted, rolled back, with their figures
fleet/events                    promotions, trainings, sessions
"""

from __future__ import annotations

from collections.abc import Sequence

import rerun.blueprint as rrb


def robot_path(robot_id: str, leaf: str = "") -> str:
    return f"robots/{robot_id}/{leaf}" if leaf else f"robots/{robot_id}"


def blueprint(robot_ids: Sequence[str]) -> rrb.Blueprint:
    """One column per robot (camera with grasps, NMN field, series), fleet panels on the right."""
    columns = [
        rrb.Vertical(
            rrb.Spatial2DView(origin=robot_path(r, "camera"), name=f"{r} camera"),
            rrb.Spatial2DView(origin=robot_path(r, "nmn"), name=f"{r} NMN correction (predicted, true)"),
            rrb.TimeSeriesView(
                origin=robot_path(r),
                contents=[f"+ {robot_path(r, 'battery')}/**", f"+ {robot_path(r, 'success_rate')}"],
                name=f"{r} battery, success",
            ),
            rrb.TextDocumentView(origin=robot_path(r, "state"), name=f"{r} state"),
            row_shares=[3, 3, 2, 1],
        )
        for r in robot_ids
    ]
    fleet = rrb.Vertical(
        rrb.TimeSeriesView(origin="fleet/homes", name="episodes per home"),
        rrb.TimeSeriesView(origin="fleet/models", name="models: held-out accuracy, loss"),
        rrb.TextLogView(origin="fleet/models/canary", name="canary decisions"),
        rrb.TextLogView(origin="fleet/events", name="events"),
        row_shares=[2, 2, 1, 2],
    )
    return rrb.Blueprint(
        rrb.Horizontal(*columns, fleet, column_shares=[3] * len(columns) + [2]), collapse_panels=True
    )
