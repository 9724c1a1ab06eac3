"""The Foxglove layout of the package (``foxglove/trajstab.json``), generated from the topic
contract so that a renamed topic renames it too.

``python -m trajstab_ros.app.layout`` prints it; ``test/test_foxglove_layout.py`` keeps the
committed file equal to it and checks every topic and message path it names against the
contract and the message definitions.

It is a layout as the Foxglove app exports and imports it (Layouts, Import from file):
``configById`` (one config per panel id ``<PanelType>!<name>``), ``layout`` (the mosaic
tree: ``first``/``second``/``direction``/``splitPercentage``, whose leaves are panel ids),
``globalVariables``, ``userNodes`` (user scripts) and ``playbackConfig``. Panels:

- 3D: the reference paths (``trajectory/markers``: every segment; ``trajectory/path``: the
  active one) and the body's pose (axes) in frame ``world``;
- Plot "trail": the body's track y(x) over the run (the 3D panel keeps no pose history);
- Plot "path errors": φ1, φ2 (``trajectory/error`` x, y); Plot "speed error": ṡ_des − ṡ
  (z); all on header stamps, i.e. simulated time;
- Plot "attitude error": the geodesic angle between ``plant/pose`` and the latest
  ``attitude/setpoint``, computed by the layout's user script (nothing more is published
  for it), and the body quaternion;
- State transitions: the active segment (``trajectory/segment``);
- Diagnostics summary: ``/diagnostics``.
"""
from __future__ import annotations

import json
import sys
from typing import Any

from trajstab_ros.contract import topics

#: Where the user script publishes (Foxglove requires this prefix for script outputs).
SCRIPT_PREFIX = "/studio_script/"
ATTITUDE_ERROR_OUTPUT = SCRIPT_PREFIX + "attitude_error"

POSE = topics.PLANT_POSE.resolved()
ERROR = topics.PATH_ERROR.resolved()
SETPOINT = topics.ATTITUDE_SETPOINT.resolved()

#: The geodesic angle (rad) between the body's attitude and the latest target, as a
#: Foxglove user script (TypeScript). Both quaternions are body→world; the angle of
#: q_t* ⊗ q is 2·atan2(|v|, |w|), accurate near 0 (where 2·acos(w) is not).
ATTITUDE_SCRIPT = f"""\
// Attitude error of trajstab_ros: geodesic angle (rad) between {POSE} and the latest
// {SETPOINT} (both body->world), 2 atan2(|v|, |w|) of q_target* (x) q.
import {{ Input }} from "./types";

type Quaternion = {{ x: number; y: number; z: number; w: number }};
type Output = {{ angle: number }};

export const inputs = ["{POSE}", "{SETPOINT}"];
export const output = "{ATTITUDE_ERROR_OUTPUT}";

let target: Quaternion | undefined = undefined;

export function angleBetween(q: Quaternion, t: Quaternion): number {{
  const w = t.w * q.w + t.x * q.x + t.y * q.y + t.z * q.z;
  const x = t.w * q.x - q.w * t.x - (t.y * q.z - t.z * q.y);
  const y = t.w * q.y - q.w * t.y - (t.z * q.x - t.x * q.z);
  const z = t.w * q.z - q.w * t.z - (t.x * q.y - t.y * q.x);
  return 2 * Math.atan2(Math.sqrt(x * x + y * y + z * z), Math.abs(w));
}}

export default function script(
  event: Input<"{POSE}"> | Input<"{SETPOINT}">,
): Output | undefined {{
  if (event.topic === "{SETPOINT}") {{
    target = event.message.quaternion;
    return undefined;
  }}
  if (target === undefined) {{
    return undefined;
  }}
  return {{ angle: angleBetween(event.message.pose.orientation, target) }};
}}
"""


def _series(path: str, label: str, color: str, header: bool = True) -> dict[str, Any]:
    return {"value": path, "enabled": True, "label": label, "color": color,
            "timestampMethod": "headerStamp" if header else "receiveTime"}


def _plot(title: str, series: list[dict[str, Any]], **extra: Any) -> dict[str, Any]:
    return {"title": title, "paths": series, "showXAxisLabels": True, "showYAxisLabels": True,
            "showLegend": True, "legendDisplay": "floating", "showPlotValuesInLegend": True,
            "isSynced": True, "xAxisVal": "timestamp", "sidebarDimension": 240, **extra}


def _split(direction: str, first: Any, second: Any, percentage: float) -> dict[str, Any]:
    return {"direction": direction, "first": first, "second": second,
            "splitPercentage": percentage}


def layout() -> dict[str, Any]:
    """The layout as a JSON-able dict (see the module docstring)."""
    markers, path = topics.MARKERS.resolved(), topics.PATH.resolved()
    scene = {
        "cameraState": {"perspective": True, "distance": 70.0, "phi": 55.0,
                        "thetaOffset": 45.0, "target": [0.0, 0.0, 0.0],
                        "targetOffset": [0.0, 0.0, 0.0],
                        "targetOrientation": [0.0, 0.0, 0.0, 1.0], "fovy": 45.0,
                        "near": 0.5, "far": 5000.0},
        "followMode": "follow-none",
        "followTf": "world",
        "scene": {"enableStats": False},
        "transforms": {},
        "topics": {
            markers: {"visible": True},
            path: {"visible": True, "type": "line", "lineWidth": 0.15,
                   "gradient": ["#d62728ff", "#d62728ff"]},
            POSE: {"visible": True, "type": "axis", "axisScale": 2.0},
        },
        "layers": {"grid": {"visible": True, "layerId": "foxglove.Grid", "frameId": "world",
                            "size": 60, "divisions": 30, "lineWidth": 1, "color": "#248eff",
                            "position": [0, 0, 0], "rotation": [0, 0, 0], "order": 1}},
        "imageMode": {},
    }
    configs: dict[str, dict[str, Any]] = {
        "3D!trajstab": scene,
        "Plot!trail": _plot("trail: y(x) of the body (m, world)", [
            _series(f"{POSE}.pose.position.y", "body", "#1f77b4")],
            xAxisVal="custom",
            xAxisPath={"value": f"{POSE}.pose.position.x", "enabled": True}),
        "Plot!path_errors": _plot("path errors φ1, φ2 (trajectory/error x, y)", [
            _series(f"{ERROR}.vector.x", "φ1", "#1f77b4"),
            _series(f"{ERROR}.vector.y", "φ2", "#ff7f0e")]),
        "Plot!speed_error": _plot("speed error ṡ_des − ṡ (m/s)", [
            _series(f"{ERROR}.vector.z", "ṡ_des − ṡ", "#2ca02c")]),
        "Plot!attitude_error": _plot("attitude error (rad) and body quaternion", [
            _series(f"{ATTITUDE_ERROR_OUTPUT}.angle", "geodesic angle to the target",
                    "#d62728", header=False),
            *(_series(f"{POSE}.pose.orientation.{axis}", f"q{axis}", color)
              for axis, color in zip("xyzw", ("#9467bd", "#8c564b", "#e377c2", "#7f7f7f"),
                                     strict=True))]),
        "StateTransitions!segment": {
            "title": "active segment",
            "paths": [{"value": f"{topics.SEGMENT.resolved()}.data",
                       "timestampMethod": "receiveTime", "label": "segment"}],
            "isSynced": True},
        "DiagnosticSummary!diagnostics": {
            "topicToRender": topics.DIAGNOSTICS_TOPIC.resolved(), "minLevel": 0,
            "pinnedIds": [], "hardwareIdFilter": "", "sortByLevel": True},
    }
    tree = _split(
        "row",
        _split("column", "3D!trajstab",
               _split("row", "Plot!trail", "StateTransitions!segment", 50.0), 65.0),
        _split("column",
               _split("column", "Plot!path_errors", "Plot!speed_error", 50.0),
               _split("column", "Plot!attitude_error", "DiagnosticSummary!diagnostics",
                      55.0),
               50.0),
        55.0)
    return {
        "configById": configs,
        "globalVariables": {},
        "userNodes": {"trajstab_attitude_error": {"name": "attitude error",
                                                  "sourceCode": ATTITUDE_SCRIPT}},
        "playbackConfig": {"speed": 1.0},
        "layout": tree,
    }


def layout_topics() -> list[str]:
    """The contract topics (resolved names) the layout shows: what a viewer with it open
    subscribes to (the user script's inputs included)."""
    text = layout_json()
    return [topic.resolved() for topic in topics.TOPICS
            if f'"{topic.resolved()}"' in text or f'"{topic.resolved()}.' in text
            or f'\\"{topic.resolved()}\\"' in text]


def layout_json() -> str:
    """The committed file's text: the layout, indented, with a final newline."""
    return json.dumps(layout(), indent=2, ensure_ascii=False) + "\n"


def main() -> None:
    sys.stdout.write(layout_json())


if __name__ == "__main__":
    main()
