"""The Foxglove app's layout for runs converted or served by launch/viewing/foxglove_mcap.py and
foxglove_live.py: a 3D panel with the drones, scans, plans and obstacles, plots of the distances, the
event log. docs/foxglove-layout.json is `write_layout` of drones 0..31 (a test keeps the two equal)."""

from __future__ import annotations

import json
from collections.abc import Iterable
from pathlib import Path
from typing import Any

from launch.viewing.foxglove_mcap import (
    DRONES_TOPIC,
    EVENTS_TOPIC,
    GOALS_TOPIC,
    METRICS_TOPIC,
    MOVING_OBSTACLES_TOPIC,
    PALETTE,
    PATH_HISTORY_TOPIC,
    PATHS_TOPIC,
    STATIC_OBSTACLES_TOPIC,
    WORLD_FRAME,
    plan_topic,
    scan_topic,
)

LAYOUT_DRONES = 32  # docs/foxglove-layout.json lists the per-drone topics of drones 0..31


def layout(drone_ids: Iterable[int] = range(LAYOUT_DRONES)) -> dict[str, Any]:
    """The Foxglove app layout for converted runs (the app's export format: configById + layout): a 3D
    panel on the world frame with every channel above, plots of /metrics, the event log."""
    topics: dict[str, Any] = {
        PATHS_TOPIC: {"visible": True},
        PATH_HISTORY_TOPIC: {"visible": True},
        DRONES_TOPIC: {"visible": True},
        GOALS_TOPIC: {"visible": True},
        STATIC_OBSTACLES_TOPIC: {"visible": True},
        MOVING_OBSTACLES_TOPIC: {"visible": True},
    }
    for i in drone_ids:
        topics[scan_topic(i)] = {
            "visible": True,
            "colorMode": "flat",
            "flatColor": PALETTE[i % len(PALETTE)] + "ff",
            "pointSize": 3,
            "pointShape": "circle",
            "decayTime": 0,
        }
        topics[plan_topic(i)] = {"visible": True}
    three_d = {
        "cameraState": {
            "perspective": True,
            "distance": 32,
            "phi": 55,
            "thetaOffset": 45,
            "targetOffset": [0, 0, 0],
            "target": [0, 0, 0],
            "targetOrientation": [0, 0, 0, 1],
            "fovy": 45,
            "near": 0.1,
            "far": 5000,
        },
        "followMode": "follow-none",
        "followTf": WORLD_FRAME,
        "scene": {
            "transforms": {"showLabel": False, "axisSize": 0.4, "lineWidth": 1, "enablePreloading": True},
            "backgroundColor": "#15171c",
        },
        "transforms": {},
        "topics": topics,
        "layers": {
            "grid": {
                "visible": True,
                "frameLocked": True,
                "label": "Grid",
                "instanceId": "grid",
                "layerId": "foxglove.Grid",
                "frameId": WORLD_FRAME,
                "size": 20,
                "divisions": 20,
                "lineWidth": 1,
                "color": "#248eff40",
                "position": [0, 0, 0],
                "rotation": [0, 0, 0],
            }
        },
        "publish": {"type": "point", "pointTopic": "/clicked_point"},
        "imageMode": {},
    }

    def series(path: str, label: str, color: str) -> dict[str, Any]:
        return {
            "value": f"{METRICS_TOPIC}.{path}",
            "enabled": True,
            "timestampMethod": "receiveTime",  # the log time: the sim clock of the converted run
            "label": label,
            "color": color,
        }

    plot_common = {
        "showXAxisLabels": True,
        "showYAxisLabels": True,
        "showLegend": True,
        "legendDisplay": "floating",
        "showPlotValuesInLegend": True,
        "isSynced": True,
        "xAxisVal": "timestamp",
        "sidebarDimension": 240,
    }
    return {
        "configById": {
            "3D!swarm": three_d,
            "Plot!distances": {
                "title": "Closest approach (m, centre distances)",
                "paths": [
                    series("min_separation_m", "drone to drone", "#4e98e2"),
                    series("min_obstacle_distance_m", "drone to obstacle surface", "#f5774d"),
                ],
                "minYValue": 0,
                **plot_common,
            },
            "Plot!speed": {
                "title": "Speed of flying drones (m/s)",
                "paths": [
                    series("speed_max_mps", "max", "#f7df71"),
                    series("speed_mean_mps", "mean", "#5cd6a9"),
                ],
                "minYValue": 0,
                **plot_common,
            },
            "RosOut!events": {
                "title": "Events",
                "searchTerms": [],
                "minLogLevel": 2,  # Info and above: presence changes (Debug) hidden until asked for
                "topicToRender": EVENTS_TOPIC,
            },
        },
        "globalVariables": {},
        "userNodes": {},
        "playbackConfig": {"speed": 1},
        "layout": {
            "direction": "row",
            "first": "3D!swarm",
            "second": {
                "direction": "column",
                "first": "Plot!distances",
                "second": {
                    "direction": "column",
                    "first": "Plot!speed",
                    "second": "RosOut!events",
                    "splitPercentage": 45,
                },
                "splitPercentage": 33,
            },
            "splitPercentage": 68,
        },
    }


def write_layout(path: str | Path, drone_ids: Iterable[int] = range(LAYOUT_DRONES)) -> Path:
    """Write `layout(drone_ids)` as the app's JSON (docs/foxglove-layout.json is this, for 0..31)."""
    path = Path(path)
    path.write_text(json.dumps(layout(drone_ids), indent=2) + "\n")
    return path
