"""foxglove/trajstab.json: a Foxglove layout (the app's import/export format) whose every
topic and message path exists in the topic contract and the message definitions, so it
cannot rot when a topic or a field is renamed; its attitude-error user script computes the
geodesic angle (run with node against the core's own angle)."""
from __future__ import annotations

import json
import re
import shutil
import subprocess
from pathlib import Path

import numpy as np
from conftest import skip_or_fail
from scipy.spatial.transform import Rotation

from trajstab_ros.app import layout as layout_module
from trajstab_ros.contract import topics
from trajstab_ros.contract.ports import message_class
from trajstab_ros.contract.topics import TOPICS, Topic
from trajstab_ros.core.attitude import geodesic_angle

ROOT = Path(__file__).resolve().parents[1]
LAYOUT_FILE = ROOT / "foxglove" / "trajstab.json"
LAYOUT = json.loads(LAYOUT_FILE.read_text())
BY_RESOLVED = {topic.resolved(): topic for topic in TOPICS}
#: Built-in panel types of the Foxglove app (its panel registry's ``type`` names).
FOXGLOVE_PANELS = {"3D", "Plot", "StateTransitions", "DiagnosticSummary",
                   "DiagnosticStatusPanel", "RawMessages", "Indicator", "Gauge", "Image",
                   "Tab", "Table", "Map", "Parameters", "Publish", "Teleop", "TopicGraph",
                   "SourceInfo", "RosOut", "VariableSlider", "Markdown"}
#: Schemas the 3D panel renders as a whole topic.
RENDERABLE = {"visualization_msgs/msg/MarkerArray", "nav_msgs/msg/Path",
              "geometry_msgs/msg/PoseStamped"}
SCRIPT = next(iter(LAYOUT["userNodes"].values()))["sourceCode"]


def field_type(message_type: str, fields: list[str]) -> str:
    """The type of ``fields`` inside ``message_type`` (rosidl names); KeyError if absent."""
    current = message_type
    for name in fields:
        assert "/" in current, f"{name} follows the primitive {current}"
        types = message_class(current).get_fields_and_field_types()
        if name not in types:
            raise KeyError(f"{current} has no field {name} (fields: {sorted(types)})")
        current = types[name]
    return current


def split_path(path: str) -> tuple[Topic, list[str]]:
    """A message path ``/topic.a.b`` -> (contract topic, [a, b]); AssertionError if the
    topic is not in the contract."""
    for name in sorted(BY_RESOLVED, key=len, reverse=True):
        if path == name:
            return BY_RESOLVED[name], []
        if path.startswith(name + "."):
            return BY_RESOLVED[name], path[len(name) + 1:].split(".")
    raise AssertionError(f"{path!r} names no topic of the contract")


def strings(node, where: str = "") -> list[tuple[str, str]]:
    """Every string in the layout (keys too) with where it is; the script's source aside."""
    found = []
    if isinstance(node, dict):
        for key, value in node.items():
            found.append((key, where))
            if key != "sourceCode":
                found += strings(value, f"{where}/{key}")
    elif isinstance(node, list):
        for index, value in enumerate(node):
            found += strings(value, f"{where}[{index}]")
    elif isinstance(node, str):
        found.append((node, where))
    return found


def script_output_fields() -> set[str]:
    match = re.search(r"type Output = \{([^}]*)\}", SCRIPT)
    assert match, "the script declares its Output type"
    return {part.split(":")[0].strip() for part in match.group(1).split(";") if part.strip()}


def test_the_committed_layout_is_the_generated_one() -> None:
    assert LAYOUT_FILE.read_text() == layout_module.layout_json(), (
        "foxglove/trajstab.json is stale: python -m trajstab_ros.app.layout > "
        "foxglove/trajstab.json")


def test_it_has_the_shape_of_a_foxglove_layout() -> None:
    assert set(LAYOUT) == {"configById", "globalVariables", "userNodes", "playbackConfig",
                           "layout"}
    configs = LAYOUT["configById"]
    leaves: list[str] = []

    def walk(node) -> None:
        if isinstance(node, str):
            leaves.append(node)
            return
        assert set(node) == {"first", "second", "direction", "splitPercentage"}, node
        assert node["direction"] in ("row", "column")
        assert 0 < node["splitPercentage"] < 100
        walk(node["first"])
        walk(node["second"])

    walk(LAYOUT["layout"])
    assert sorted(leaves) == sorted(configs), "the mosaic's leaves are the panel ids"
    for panel_id in configs:
        panel_type, _, name = panel_id.partition("!")
        assert panel_type in FOXGLOVE_PANELS and name, panel_id
    for script in LAYOUT["userNodes"].values():
        assert set(script) == {"name", "sourceCode"}


def test_every_topic_and_message_path_exists() -> None:
    named: set[Topic] = set()
    output_fields = script_output_fields()
    for text, where in strings({k: v for k, v in LAYOUT.items() if k != "userNodes"}):
        if not text.startswith("/"):
            continue
        if text.startswith(layout_module.SCRIPT_PREFIX):  # the user script's output
            topic, _, field = text.partition(".")
            assert topic == layout_module.ATTITUDE_ERROR_OUTPUT and field in output_fields, (
                where, text)
            assert f'export const output = "{topic}";' in SCRIPT
            continue
        topic, fields = split_path(text)
        named.add(topic)
        leaf = field_type(topic.type, fields)
        if "/topics" in where and where.endswith("/topics"):
            assert not fields and topic.type in RENDERABLE, (where, text)
        elif "/paths" in where or "xAxisPath" in where:  # plotted: a number or a string
            assert leaf in ("double", "string"), (where, text, leaf)
    assert {topics.MARKERS, topics.PATH, topics.PLANT_POSE, topics.PATH_ERROR,
            topics.SEGMENT, topics.DIAGNOSTICS_TOPIC} <= named


def test_the_plots_show_the_errors_the_issue_asks_for() -> None:
    configs = LAYOUT["configById"]
    plotted = {series["value"] for config in configs.values()
               for series in config.get("paths", [])}
    error = topics.PATH_ERROR.resolved()
    assert {f"{error}.vector.x", f"{error}.vector.y", f"{error}.vector.z"} <= plotted
    assert f"{layout_module.ATTITUDE_ERROR_OUTPUT}.angle" in plotted
    assert configs["DiagnosticSummary!diagnostics"]["topicToRender"] == \
        topics.DIAGNOSTICS_TOPIC.resolved()


def test_the_script_reads_contract_topics_and_existing_fields() -> None:
    inputs = json.loads(re.search(r"export const inputs = (\[[^\]]*\]);", SCRIPT).group(1))
    types = [split_path(name)[0].type for name in inputs]
    assert split_path(inputs[0])[1] == [] and split_path(inputs[1])[1] == []
    accessed = re.findall(r"event\.message\.([\w.]+)", SCRIPT)
    assert accessed
    for path in accessed:
        assert any(_resolves(message_type, path.split(".")) for message_type in types), path
    for literal in re.findall(r'"(/[^"]*)"', SCRIPT):  # every topic it spells
        assert literal in inputs or literal == layout_module.ATTITUDE_ERROR_OUTPUT, literal


def _resolves(message_type: str, fields: list[str]) -> bool:
    try:
        field_type(message_type, fields)
    except KeyError:
        return False
    return True


def _as_javascript(source: str) -> str:
    """The script without its TypeScript: the import, the type aliases, the annotations."""
    lines = [line for line in source.splitlines()
             if not line.startswith(("import ", "type "))]
    text = "\n".join(lines)
    text = re.sub(r":\s*Input<[^>]*>(\s*\|\s*Input<[^>]*>)*", "", text)
    text = re.sub(r"\):\s*(Output \| undefined|number)\s*\{", ") {", text)
    text = re.sub(r":\s*Quaternion(\s*\|\s*undefined)?", "", text)
    return text.replace("export default function", "function").replace("export ", "")


def test_the_attitude_script_computes_the_geodesic_angle(tmp_path) -> None:
    if shutil.which("node") is None:
        skip_or_fail("needs node (Node.js) to run the layout's user script")
    rng = np.random.default_rng(3)
    targets = Rotation.random(40, random_state=rng)
    small = Rotation.from_rotvec(rng.normal(size=(40, 3)) * 1e-7)
    bodies = np.concatenate([Rotation.random(40, random_state=rng).as_quat(),
                             (targets * small).as_quat()])  # near the target too
    targets_q = np.concatenate([targets.as_quat(), targets.as_quat()])
    flip = rng.random(len(bodies)) < 0.5  # q and −q are the same attitude
    bodies[flip] *= -1.0
    pose_topic, setpoint_topic = json.loads(
        re.search(r"export const inputs = (\[[^\]]*\]);", SCRIPT).group(1))
    harness = _as_javascript(SCRIPT) + f"""
const pairs = {json.dumps([[list(b), list(t)] for b, t in zip(bodies, targets_q, strict=True)])};
const q = ([x, y, z, w]) => ({{ x, y, z, w }});
const angles = [];
for (const [body, target] of pairs) {{
  script({{ topic: "{setpoint_topic}", message: {{ quaternion: q(target) }} }});
  const pose = {{ pose: {{ orientation: q(body) }} }};
  angles.push(script({{ topic: "{pose_topic}", message: pose }}).angle);
}}
console.log(JSON.stringify(angles));
"""
    program = tmp_path / "script.js"
    program.write_text(harness)
    result = subprocess.run(["node", str(program)], capture_output=True, text=True,
                            timeout=60)
    assert result.returncode == 0, result.stderr
    angles = np.array(json.loads(result.stdout))
    expected = np.array([geodesic_angle(Rotation.from_quat(b).as_matrix(),
                                        Rotation.from_quat(t).as_matrix())
                         for b, t in zip(bodies, targets_q, strict=True)])
    np.testing.assert_allclose(angles[:40], expected[:40], rtol=0, atol=1e-12)
    # Near the target the angle keeps its relative accuracy (2·acos(w) would give 0).
    np.testing.assert_allclose(angles[40:], np.linalg.norm(small.as_rotvec(), axis=1),
                               rtol=1e-6)


def test_layout_topics_are_the_contract_topics_the_layout_names() -> None:
    named = set()
    for text, _ in strings(LAYOUT):
        if text.startswith("/") and not text.startswith(layout_module.SCRIPT_PREFIX):
            named.add(split_path(text)[0].resolved())
    named |= set(json.loads(re.search(r"export const inputs = (\[[^\]]*\]);",
                                      SCRIPT).group(1)))
    assert sorted(layout_module.layout_topics()) == sorted(named)
