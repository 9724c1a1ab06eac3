"""The docs stay true: docs/parameters.md's tables, docs/ARCHITECTURE.md's topic and QoS
tables and the topics it names match the code, the example file of docs/scenarios.md runs,
every figure exists, and every page's links resolve inside the repository."""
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
DOCS = ROOT / "docs"
PAGES = [ROOT / "README.md", *sorted(DOCS.glob("*.md"))]
ARCHITECTURE = (DOCS / "ARCHITECTURE.md").read_text()
PARAMETERS = (DOCS / "parameters.md").read_text()
SCENARIOS = (DOCS / "scenarios.md").read_text()
EXAMPLE = ROOT / "examples" / "custom_paths.yaml"


@pytest.mark.parametrize("node", NODE_NAMES)
def test_parameter_table_equals_the_schema(node: str) -> None:
    assert docs.parameter_table(node) in PARAMETERS, (
        f"docs/parameters.md's table for {node} is stale: paste `python -m trajstab_ros.app.docs`")


def test_architecture_names_every_contract_topic() -> None:
    from trajstab_ros.contract.topics import TOPICS

    for topic in TOPICS:
        assert f"`{topic.name}`" in ARCHITECTURE, f"no docs for topic {topic.name}"


def test_scenarios_show_the_example_params_file_and_it_runs() -> None:
    text = EXAMPLE.read_text()
    assert f"```yaml\n{text}```" in SCENARIOS
    params = load_params_file(EXAMPLE)
    config = loop_config_from_parameters(params)
    run = run_discrete(config, duration=1.5)
    assert run.segment[-1] == 1, "the example should reach its second segment"
    assert abs(run.phi1[0]) > 10 * abs(run.phi1[-1])


@pytest.mark.parametrize("page", PAGES, ids=lambda page: page.name)
def test_figures_exist(page: Path) -> None:
    for image in re.findall(r"\]\(([^)]+\.png)\)", page.read_text()):
        assert (page.parent / image).stat().st_size > 10_000, (page.name, image)


def test_the_readme_is_short_and_indexes_every_page() -> None:
    readme = (ROOT / "README.md").read_text()
    assert readme.count("\n") <= 300
    for page in DOCS.glob("*.md"):
        assert f"](docs/{page.name})" in readme, f"README does not link docs/{page.name}"


def test_architecture_tables_equal_the_contract() -> None:
    assert docs.topic_table() in ARCHITECTURE, (
        "docs/ARCHITECTURE.md's topic table is stale: paste "
        "`python -m trajstab_ros.app.docs --topics`")
    assert docs.qos_table() in ARCHITECTURE, (
        "docs/ARCHITECTURE.md's QoS table is stale: paste `python -m trajstab_ros.app.docs --qos`")


def _anchors(text: str) -> set[str]:
    """GitHub's anchors of a page's headings (lower case, punctuation dropped, spaces -)."""
    return {re.sub(r"[^\w\- ]", "", heading.strip().lower()).replace(" ", "-")
            for heading in re.findall(r"^#+ (.+)$", text, flags=re.MULTILINE)}


@pytest.mark.parametrize("path", PAGES, ids=lambda page: page.name)
def test_the_docs_point_only_into_the_repository(path: Path) -> None:
    text = path.read_text()
    for target, anchor in re.findall(r"\]\(([^)#\s]*)(?:#([^)\s]+))?\)", text):
        if "://" in target:
            continue
        resolved = (path.parent / target).resolve() if target else path
        assert resolved.is_relative_to(ROOT) and resolved.exists(), f"{path.name}: {target}"
        if anchor and resolved.suffix == ".md":
            assert anchor in _anchors(resolved.read_text()), f"{path.name}: {target}#{anchor}"
    assert "../shared" not in text, f"{path.name} points outside the repository"
