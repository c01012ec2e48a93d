"""A Foxglove layout for the view files (``OUT/ttpipe.foxglove-layout.json``).

The file is in the format of the Foxglove app's own *Export layout* (``configById``,
``layout``, ``globalVariables``, ``userNodes``, ``playbackConfig``), which its *Layouts ->
Import from file...* reads. The panel configurations are built with the Foxglove SDK's typed
layout classes (:mod:`foxglove.layouts`), so their keys are the published ones:

- a 3-D panel rendered in the lab frame, the camera following the humerus's position (not its
  rotation, so the lab stays upright while the arm moves), the frame axes labelled;
- a plot of the three TT angles (``/angles/tt``), one of |F| of both SmartWheels;
- the log panel on ``/phases`` (push and recovery starts, the trial's notes).

One layout serves every view file (topics a file lacks stay empty).
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

import foxglove.layouts as fl

from pipeline.io.tables import atomic_write_bytes
from pipeline.io.trial import SIDES
from pipeline.view.messages import HUMERUS, LAB
from pipeline.view.writer import PHASES_TOPIC, SCENE_TOPIC, angle_topic, wheel_topic

__all__ = ["LAYOUT_NAME", "layout", "write_layout"]

LAYOUT_NAME = "ttpipe.foxglove-layout.json"
_TT = (("plane_of_elevation_deg", "plane of elevation", "#4e98e2"),
       ("elevation_deg", "elevation", "#f5774d"),
       ("internal_rotation_deg", "internal rotation", "#3fb950"))
_WHEEL_COLOURS = {"left": "#d2a8ff", "right": "#f7df71"}


def _config(model: Any) -> dict[str, Any]:
    """A typed SDK config as the JSON object Foxglove stores (unset fields left out)."""
    return json.loads(model.to_json())


def layout() -> dict[str, Any]:
    """The layout as a JSON-compatible dict (see the module docstring).

    >>> panels = layout()["configById"]
    >>> sorted(k.split("!")[0] for k in panels)
    ['3D', 'Plot', 'Plot', 'RosOut']
    >>> panels["3D!ttpipe-view"]["followTf"], panels["RosOut!ttpipe-phases"]["topicToRender"]
    ('humerus', '/phases')
    """
    three_d = fl.ThreeDeeConfig(
        follow_tf=HUMERUS,
        follow_mode="follow-position",
        fixed_frame=LAB,
        camera_state=fl.ThreeDeeCameraState(
            perspective=True, distance=2.5, phi=60.0, theta_offset=-60.0, fovy=45.0,
            near=0.01, far=100.0, target=(0.0, 0.0, 0.0), target_offset=(0.0, 0.0, 0.0),
            target_orientation=(0.0, 0.0, 0.0, 1.0),
        ),
        scene=fl.BaseRendererSceneSettings(
            transforms=fl.BaseRendererTransforms(show_label=True, axis_size=0.15, visible=True)
        ),
        topics={SCENE_TOPIC: fl.BaseRendererSceneUpdateTopicSettings(visible=True)},
        layers={"grid": fl.BaseRendererGridLayerSettings(
            instance_id="grid", label="Grid (1 m)", frame_id=LAB, size=20.0, divisions=20,
            visible=True)},
    )
    angles = fl.PlotConfig(
        paths=[fl.PlotSeries(value=f"{angle_topic('tt')}.{field}", label=f"TT {label} (deg)",
                             color=colour, enabled=True, timestamp_method="receiveTime")
               for field, label, colour in _TT],
        show_legend=True, legend_display="floating", is_synced=True, x_axis_val="timestamp",
        y_axis_label="deg",
    )
    force = fl.PlotConfig(
        paths=[fl.PlotSeries(value=f"{wheel_topic(side)}.total_force_n",
                             label=f"|F| {side} SmartWheel (N)", color=_WHEEL_COLOURS[side],
                             enabled=True, timestamp_method="receiveTime")
               for side in SIDES],
        show_legend=True, legend_display="floating", is_synced=True, x_axis_val="timestamp",
        y_axis_label="N",
    )
    log = fl.LogConfig(topic_to_render=PHASES_TOPIC, min_log_level=1, search_terms=[])
    ids = {"3d": "3D!ttpipe-view", "angles": "Plot!ttpipe-tt", "force": "Plot!ttpipe-force",
           "log": "RosOut!ttpipe-phases"}
    return {
        "configById": {
            ids["3d"]: _config(three_d),
            ids["angles"]: _config(angles),
            ids["force"]: _config(force),
            ids["log"]: _config(log),
        },
        "globalVariables": {},
        "userNodes": {},
        "playbackConfig": {"speed": 1},
        "layout": {
            "direction": "row",
            "first": ids["3d"],
            "second": {
                "direction": "column",
                "first": ids["angles"],
                "second": {"direction": "column", "first": ids["force"], "second": ids["log"],
                           "splitPercentage": 55},
                "splitPercentage": 45,
            },
            "splitPercentage": 55,
        },
    }


def write_layout(out_dir: str | os.PathLike[str]) -> Path:
    """Write :func:`layout` to ``out_dir/ttpipe.foxglove-layout.json`` (atomically)."""
    path = Path(out_dir) / LAYOUT_NAME
    atomic_write_bytes(path, (json.dumps(layout(), indent=2) + "\n").encode())
    return path
