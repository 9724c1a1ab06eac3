"""Packaging: the package installs with colcon and resolves like `ros2 run` does.

The list of executables comes from the package's own metadata (its console-script entry
points), so an executable added in setup.py is tested here without editing this file. The
colcon workspace is conftest's ``colcon_workspace`` (built once, shared with the tests that
drive it with the ROS 2 tools).
"""
from __future__ import annotations

import ast
import os
import re
import subprocess
import sys
import sysconfig
from importlib import metadata
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = "trajstab_ros"

# Top-level import -> rosdep key declared in package.xml.
ROSDEP_KEYS = {
    "rclpy": "rclpy",
    "builtin_interfaces": "builtin_interfaces",
    "rcl_interfaces": "rcl_interfaces",
    "geometry_msgs": "geometry_msgs",
    "std_msgs": "std_msgs",
    "rosgraph_msgs": "rosgraph_msgs",
    "visualization_msgs": "visualization_msgs",
    "nav_msgs": "nav_msgs",
    "diagnostic_msgs": "diagnostic_msgs",
    "ament_index_python": "ament_index_python",
    # The launch files (share/trajstab_ros/launch) and app/launch_actions.py, which only
    # they import: a ROS package that installs launch files runs them with these.
    "launch": "launch",
    "launch_ros": "launch_ros",
    "numpy": "python3-numpy",
    "scipy": "python3-scipy",
    "sympy": "python3-sympy",
    "yaml": "python3-yaml",
    "matplotlib": "python3-matplotlib",
    "rich": "python3-rich",
}
# Imports with no rosdep key: installed with pip on a ROS machine (docs/limitations.md says so);
# zstandard and lz4 (MCAP chunk compression) come with `pip install mcap`.
PIP_ONLY = {"mcap", "zstandard", "lz4"}
#: Imports of optional features, from pip, by the setup.py extra that installs them
#: (`trajstab sweep` / `tune`: dask.distributed and dask's config, optuna, pandas; the live
#: view: foxglove-sdk; its bench viewer: websockets).
EXTRA_ONLY = {"distributed": ("sweep", "dask"), "dask": ("sweep", "dask"),
              "optuna": ("sweep", "optuna"),
              "pandas": ("sweep", "pandas"), "foxglove": ("live", "foxglove-sdk"),
              "websockets": ("live", "websockets")}


def console_scripts() -> list[str]:
    """Executable names declared by the installed distribution."""
    dist = metadata.distribution(PACKAGE)
    names = [ep.name for ep in dist.entry_points if ep.group == "console_scripts"]
    assert names, "the package declares no console scripts"
    return sorted(names)


def _optional_imports(tree: ast.AST) -> set[int]:
    """ids of import nodes guarded by `try: ... except ImportError` (optional features)."""
    guarded: set[int] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Try) and any(
                isinstance(h.type, ast.Name) and h.type.id in ("ImportError",
                                                               "ModuleNotFoundError")
                for h in node.handlers):
            guarded.update(id(inner) for stmt in node.body for inner in ast.walk(stmt))
    return guarded


def runtime_imports() -> set[str]:
    """Top-level modules the package needs (imported anywhere in it or its launch files, not
    optional), minus stdlib and itself."""
    found: set[str] = set()
    for path in [*(ROOT / PACKAGE).rglob("*.py"), *(ROOT / "launch").glob("*.launch.py")]:
        tree = ast.parse(path.read_text(), filename=str(path))
        optional = _optional_imports(tree)
        for node in ast.walk(tree):
            if id(node) in optional:
                continue
            if isinstance(node, ast.Import):
                found.update(alias.name.split(".")[0] for alias in node.names)
            elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                found.add(node.module.split(".")[0])
    return {name for name in found
            if name not in sys.stdlib_module_names and name not in ("__future__", PACKAGE)}


def test_package_xml_is_valid_format_3_ament_python() -> None:
    from catkin_pkg.package import parse_package

    package = parse_package(str(ROOT / "package.xml"))  # validates, raises on errors
    package.validate()
    assert package.name == PACKAGE
    assert package.package_format == 3
    assert package.get_build_type() == "ament_python"


def test_package_xml_declares_every_import() -> None:
    from catkin_pkg.package import parse_package

    package = parse_package(str(ROOT / "package.xml"))
    declared = {dep.name for dep in package.exec_depends}
    imports = runtime_imports()
    unknown = imports - set(ROSDEP_KEYS) - PIP_ONLY - set(EXTRA_ONLY)
    assert not unknown, f"imports with no known rosdep key (add to ROSDEP_KEYS): {unknown}"
    missing = {ROSDEP_KEYS[name] for name in imports - PIP_ONLY - set(EXTRA_ONLY)} - declared
    assert not missing, f"package.xml lacks exec_depend for: {sorted(missing)}"


def test_install_requires_cover_non_ros_imports() -> None:
    requires = metadata.requires(PACKAGE) or []
    base = {r.split(";")[0].split("[")[0].split(">")[0].split("=")[0].strip().lower()
            for r in requires if "extra ==" not in r}
    pypi_name = {"yaml": "pyyaml"}
    for module in runtime_imports():
        if ROSDEP_KEYS.get(module, "").startswith("python3-") or module in PIP_ONLY:
            assert pypi_name.get(module, module) in base, f"{module} not in install_requires"


def test_extras_cover_the_optional_imports() -> None:
    requires = metadata.requires(PACKAGE) or []
    for module, (extra, pypi) in EXTRA_ONLY.items():
        assert module in runtime_imports(), f"{module} is no longer imported: drop it here"
        assert any(r.startswith(pypi) and f'extra == "{extra}"' in r for r in requires), (
            f"{pypi} (imported as {module}) is not in the '{extra}' extra")


def test_the_distribution_holds_only_the_package(tmp_path) -> None:
    """What pip installs is what setup.py's ``packages`` finds: a stray top-level package
    (the repository's old ``bench/`` with an ``__init__.py``) would land in every user's
    site-packages as ``import bench``. The egg-info of this checkout lists the top-level
    names and every installed module."""
    result = subprocess.run(
        [sys.executable, "setup.py", "-q", "egg_info", "--egg-base", str(tmp_path)],
        cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stderr
    (info,) = tmp_path.glob("*.egg-info")
    assert (info / "top_level.txt").read_text().split() == [PACKAGE]
    packages = {str(Path(path).parent) for path in (info / "SOURCES.txt").read_text().split()
                if path.endswith("__init__.py")}
    assert packages and all(p.split("/")[0] == PACKAGE for p in packages), sorted(packages)


@pytest.mark.parametrize("name", console_scripts())
def test_console_script_is_on_venv_path(name: str) -> None:
    scripts = Path(sysconfig.get_path("scripts"))
    assert (scripts / name).exists(), f"pip did not install the console script {name}"


def test_colcon_installs_config_launch_files_and_marker(colcon_workspace) -> None:
    ws, _ = colcon_workspace
    share = ws / "install" / PACKAGE / "share"
    assert (share / "ament_index" / "resource_index" / "packages" / PACKAGE).exists()
    assert (share / PACKAGE / "package.xml").exists()
    configs = {p.name for p in (share / PACKAGE / "config").glob("*.yaml")}
    assert configs == {p.name for p in (ROOT / "config").glob("*.yaml")}
    launch_files = {p.name for p in (share / PACKAGE / "launch").glob("*.launch.py")}
    assert launch_files == {p.name for p in (ROOT / "launch").glob("*.launch.py")}
    assert "sim.launch.py" in launch_files
    layout = share / PACKAGE / "foxglove" / "trajstab.json"
    assert layout.read_text() == (ROOT / "foxglove" / "trajstab.json").read_text()


RESOLVE = """
import os, sys
from ament_index_python.packages import get_package_prefix
prefix = get_package_prefix(sys.argv[1])
path = os.path.join(prefix, 'lib', sys.argv[1], sys.argv[2])
assert os.path.isfile(path) and os.access(path, os.X_OK), path
print(path)
"""


@pytest.mark.parametrize("name", console_scripts())
def test_ros2_run_resolves_and_starts(colcon_workspace, name: str, subprocess_env) -> None:
    """Resolve through the ament index exactly as `ros2 run` does, then run `--help`."""
    ws, env = colcon_workspace
    env = {**env, "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST",
           "ROS_DOMAIN_ID": subprocess_env["ROS_DOMAIN_ID"]}
    found = subprocess.run([sys.executable, "-c", RESOLVE, PACKAGE, name], env=env,
                           capture_output=True, text=True, timeout=60)
    assert found.returncode == 0, found.stderr
    executable = Path(found.stdout.strip())
    assert executable.is_relative_to(ws / "install"), executable
    helped = subprocess.run([str(executable), "--help"], env=env, capture_output=True,
                            text=True, timeout=120)
    assert helped.returncode == 0, helped.stdout + helped.stderr
    assert re.match(rf"usage: {re.escape(name)}\s", helped.stdout), helped.stdout
    assert "Traceback" not in helped.stderr


def test_installed_module_comes_from_the_workspace(colcon_workspace) -> None:
    ws, env = colcon_workspace
    probe = "import trajstab_ros; print(trajstab_ros.__file__)"
    where = subprocess.run([sys.executable, "-c", probe], env=env, capture_output=True,
                           text=True, timeout=60, cwd=os.sep)
    assert where.returncode == 0, where.stderr
    assert Path(where.stdout.strip()).is_relative_to(ws / "install")
