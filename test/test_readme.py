"""The docs stay true: the README's parameter tables, topics and example file match the
code, docs/ARCHITECTURE.md's topic and QoS tables match the contract, and both point only
to files in the repository."""
from __future__ import annotations

import re
from pathlib import Path

import pytest

from trajstab_ros.app import docs
from trajstab_ros.core.config import loop_config_from_parameters
from trajstab_ros.core.reference import run_discrete
from trajstab_ros.core.scenarios import load_params_file
from trajstab_ros.core.schema import NODE_NAMES

ROOT = Path(__file__).resolve().parents[1]
README = (ROOT / "README.md").read_text()
ARCHITECTURE = (ROOT / "docs" / "ARCHITECTURE.md").read_text()
EXAMPLE = ROOT / "examples" / "custom_paths.yaml"


@pytest.mark.parametrize("node", NODE_NAMES)
def test_readme_parameter_table_equals_the_schema(node: str) -> None:
    assert docs.parameter_table(node) in README, (
        f"README's table for {node} is stale: paste `python -m trajstab_ros.app.docs`")


def test_readme_names_every_contract_topic() -> None:
    from trajstab_ros.contract.topics import TOPICS

    for topic in TOPICS:
        assert f"`{topic.name}`" in README, f"README does not document topic {topic.name}"


def test_readme_shows_the_example_params_file_and_it_runs() -> None:
    text = EXAMPLE.read_text()
    assert f"```yaml\n{text}```" in README
    params = load_params_file(EXAMPLE)
    config = loop_config_from_parameters(params)
    run = run_discrete(config, duration=1.5)
    assert run.segment[-1] == 1, "the example should reach its second segment"
    assert abs(run.phi1[0]) > 10 * abs(run.phi1[-1])


def test_readme_figures_exist() -> None:
    for image in re.findall(r"\]\((docs/figures/[^)]+\.png)\)", README):
        assert (ROOT / image).stat().st_size > 10_000, image


def test_readme_topic_table_equals_the_contract() -> None:
    assert docs.topic_table() in README, (
        "README's topic table is stale: paste `python -m trajstab_ros.app.docs --topics`")


def test_architecture_tables_equal_the_contract() -> None:
    assert docs.topic_table() in ARCHITECTURE, (
        "docs/ARCHITECTURE.md's topic table is stale: paste "
        "`python -m trajstab_ros.app.docs --topics`")
    assert docs.qos_table() in ARCHITECTURE, (
        "docs/ARCHITECTURE.md's QoS table is stale: paste `python -m trajstab_ros.app.docs --qos`")


@pytest.mark.parametrize("document", ["README.md", "docs/ARCHITECTURE.md"])
def test_the_docs_point_only_into_the_repository(document: str) -> None:
    path = ROOT / document
    text = path.read_text()
    for target in re.findall(r"\]\(([^)#\s]+)", text):  # markdown links
        if "://" in target:
            continue
        resolved = (path.parent / target).resolve()
        assert resolved.is_relative_to(ROOT) and resolved.exists(), f"{document}: {target}"
    assert "../shared" not in text, f"{document} points outside the repository"
