"""The run's layout in the viewer, and the series styles: sent once per run, by the process that owns the
layout (learner, trainer or launcher)."""

from __future__ import annotations

import rerun as rr
import rerun.blueprint as rrb

SERIES_COLORS = {
    "learner/loss/q": (230, 85, 13),
    "learner/loss/v": (49, 130, 189),
    "learner/loss/policy": (117, 107, 177),
    "learner/loss/discriminator": (49, 163, 84),
    "learner/support/replay": (49, 130, 189),
    "learner/support/demo": (230, 85, 13),
    "learner/discriminator/accuracy": (49, 163, 84),
    "learner/reward/augmented": (214, 39, 40),
    "evaluation/return/mean": (31, 119, 180),
    "evaluation/return/upper": (158, 202, 225),
    "evaluation/return/lower": (158, 202, 225),
    "sim/episode/true_return": (31, 119, 180),
    "sim/episode/delayed_return": (255, 127, 14),
    "sim/reward/delayed": (255, 127, 14),
}


def make_blueprint(robot: str = "evaluation/robot") -> rrb.Blueprint:
    """The run's layout: learning curves, learner diagnostics, the robot in 3D and the text log."""
    # Every plot shows the whole timeline (a live viewer otherwise keeps the width it saw first and scrolls),
    # so learning curves line up with the losses; zooming still works.
    whole = rr.TimeRange(start=rr.TimeRangeBoundary.infinite(), end=rr.TimeRangeBoundary.infinite())

    def ts(**kw) -> rrb.TimeSeriesView:
        return rrb.TimeSeriesView(axis_x=rrb.TimeAxis(view_range=whole), **kw)

    learning = rrb.Vertical(
        ts(
            name="Evaluation return (true, undelayed)",
            origin="/evaluation",
            contents=["+ /evaluation/return/**", "+ /evaluation/returns"],
        ),
        ts(
            name="Training episodes: true / delayed return",
            origin="/sim/episode",
            contents=["+ /sim/episode/true_return", "+ /sim/episode/delayed_return"],
        ),
        ts(name="Delayed reward stream", origin="/sim/reward", contents=["+ /sim/reward/delayed"]),
    )
    learner = rrb.Vertical(
        ts(name="Critic losses (Q, V)", origin="/learner/loss", contents=["+ /learner/loss/q", "+ /learner/loss/v"]),
        ts(
            name="Policy & discriminator losses",
            origin="/learner/loss",
            contents=["+ /learner/loss/policy", "+ /learner/loss/discriminator"],
        ),
        ts(
            name="Support (replay vs demo) & discriminator accuracy",
            origin="/learner",
            contents=["+ /learner/support/**", "+ /learner/discriminator/accuracy"],
        ),
        ts(name="Augmented (KL) reward", origin="/learner/reward"),
    )
    other = "sim/robot" if robot == "evaluation/robot" else "evaluation/robot"
    views_3d = [
        rrb.Spatial3DView(
            name=f"Robot ({r.split('/')[0].replace('sim', 'training')})",
            origin=f"/{r}",
            eye_controls=rrb.EyeControls3D(
                position=[0.0, -3.5, 1.4], look_target=[0.0, 0.0, 0.7], eye_up=[0, 0, 1], tracking_entity=f"/{r}/root"
            ),
        )
        for r in (robot, other)
    ]
    side = rrb.Vertical(
        rrb.Tabs(*views_3d),
        ts(name="Updates / s", origin="/learner/throughput"),
        ts(name="Replay size", origin="/learner/replay"),
        rrb.TextLogView(name="Log", origin="/"),
        row_shares=[3, 1, 1, 1.5],
    )
    return rrb.Blueprint(
        rrb.Horizontal(learning, learner, side, column_shares=[1, 1, 1.2]),
        rrb.BlueprintPanel(state="collapsed"),
        rrb.SelectionPanel(state="collapsed"),
        rrb.TimePanel(timeline="env_step", state="collapsed"),
        collapse_panels=False,
    )


def send_layout(rec: rr.RecordingStream, run_id: str) -> None:
    """The recording's name, the layout and the series styles (static)."""
    rec.send_recording_name(run_id)
    rec.send_blueprint(make_blueprint())
    for path, color in SERIES_COLORS.items():
        rec.log(path, rr.SeriesLines(colors=[color], names=[path.rsplit("/", 1)[-1]]), static=True)
    rec.log("evaluation/returns", rr.SeriesPoints(markers="circle", marker_sizes=3.0), static=True)
