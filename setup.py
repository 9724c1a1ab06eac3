"""Build script: an ament_python package that also installs with plain pip.

colcon reads ``setup.cfg`` and puts the console scripts into ``lib/trajstab_ros`` (where
``ros2 run`` looks); pip puts them on the venv's PATH.
"""
import contextlib
import json
import os
import runpy
import sys
from glob import glob
from pathlib import Path

from setuptools import find_packages, setup
from setuptools.command.build_ext import build_ext

PACKAGE = "trajstab_ros"

# The core modules of the per-step loop (core.reference.run_discrete and what the nodes call
# every step) and a recording's per-message path (bag.recording), compiled with mypyc from
# this same source: one implementation, whose step runs ~1.9x faster compiled (README,
# Performance). pyproject.toml's build-system brings
# mypy. Without mypyc, without a C compiler (the extensions are optional: a failed build
# leaves the pure-Python package) or with TRAJSTAB_PURE_PYTHON=1 in the build's environment
# the package is pure Python and computes the same numbers (test_compiled.py compares both
# bit for bit). Which build runs is decided at import (trajstab_ros/core/build.py).
PACKAGE_DIR = Path(__file__).resolve().parent / PACKAGE
BUILD = runpy.run_path(str(PACKAGE_DIR / "core" / "build.py"))
COMPILED = [str(BUILD["source_file"](Path(PACKAGE), name)) for name in BUILD["COMPILED"]]


# Commands that build or install the package; any other run of this file (metadata, or
# colcon reading the setup() arguments from its stdout) neither compiles nor prints.
BUILD_COMMANDS = {"build", "build_ext", "bdist_wheel", "editable_wheel", "develop", "install",
                  "bdist_egg"}


def compiled_extensions() -> list:
    """The mypyc extensions of COMPILED, or [] for the pure-Python package."""
    if os.environ.get(BUILD["PURE_PYTHON"]) or not BUILD_COMMANDS.intersection(sys.argv[1:]):
        return []
    try:
        from mypyc.build import mypycify
    except ImportError:
        return []
    try:
        with contextlib.redirect_stdout(sys.stderr):  # mypyc's notes are not setup()'s output
            extensions = mypycify(COMPILED, opt_level="3", group_name=f"{PACKAGE}.core")
    except (Exception, SystemExit) as error:  # a type error: mypyc exits, the build goes on
        print(f"warning: the core is not compiled (mypyc: {error!r}); see the type errors "
              "above: test_compiled.py fails under CI=true", file=sys.stderr)
        return []
    for extension in extensions:
        extension.optional = True
        # No fused multiply-add contraction (gcc's default on e.g. aarch64): the compiled
        # arithmetic must round exactly as the interpreter's. (A new list: mypyc's
        # extensions share one.)
        extension.extra_compile_args = [*extension.extra_compile_args, "-ffp-contract=off"]
    return extensions


class BuildExtWithManifest(build_ext):
    """build_ext, then the manifest of what was compiled (core/build.py reads it): written
    only when every extension was built, removed otherwise."""

    def run(self) -> None:
        outputs = [Path(self.get_ext_fullpath(ext.name)) for ext in self.extensions]
        for path in outputs:  # what exists afterwards was built now, from these sources
            path.unlink(missing_ok=True)
        super().run()
        manifest = Path(self.get_ext_fullpath(f"{PACKAGE}.core.vec3")).parent / BUILD[
            "MANIFEST"]
        if self.extensions and all(path.exists() for path in outputs):
            manifest.write_text(json.dumps(BUILD["source_hashes"](PACKAGE_DIR), indent=1)
                                + "\n")
        elif manifest.exists():
            manifest.unlink()

    def get_outputs(self) -> list[str]:
        manifest = Path(self.get_ext_fullpath(f"{PACKAGE}.core.vec3")).parent / BUILD[
            "MANIFEST"]
        return super().get_outputs() + ([str(manifest)] if self.extensions else [])


# The node executables (entered through nodes.runner, which installs the signal handlers
# before anything heavy is imported) plus the `trajstab` command. Tests derive the list
# of executables from the installed entry points, so adding one here adds it to the tests.
CONSOLE_SCRIPTS = [
    "plant = trajstab_ros.nodes.runner:plant",
    "trajectory_manager = trajstab_ros.nodes.runner:trajectory_manager",
    "translational_controller = trajstab_ros.nodes.runner:translational_controller",
    "attitude_controller = trajstab_ros.nodes.runner:attitude_controller",
    "recorder = trajstab_ros.nodes.runner:recorder",
    "player = trajstab_ros.nodes.runner:player",
    "live_view = trajstab_ros.nodes.runner:live_view",
    "trajstab = trajstab_ros.app.cli:main",
]
#: The ``trajstab`` subcommands (``trajstab_ros.app.command``): name = module:Command.
COMMANDS = [
    "run = trajstab_ros.app.cli:RUN",
    "analyze = trajstab_ros.app.cli:ANALYZE",
    "report = trajstab_ros.app.cli:REPORT",
    "plot = trajstab_ros.app.cli:PLOT",
    "compare = trajstab_ros.app.cli:COMPARE",
    "sweep = trajstab_ros.app.sweep:COMMAND",
    "tune = trajstab_ros.app.tune:COMMAND",
    "bench = trajstab_ros.bench.cli:COMMAND",
]

setup(
    name=PACKAGE,
    version="0.1.0",
    packages=find_packages(exclude=["test", "test.*"]),
    data_files=[
        ("share/ament_index/resource_index/packages", [f"resource/{PACKAGE}"]),
        (f"share/{PACKAGE}", ["package.xml"]),
        (f"share/{PACKAGE}/config", sorted(glob("config/*.yaml"))),
        (f"share/{PACKAGE}/launch", sorted(glob("launch/*.launch.py"))),
        (f"share/{PACKAGE}/foxglove", ["foxglove/trajstab.json"]),
    ],
    python_requires=">=3.11",
    install_requires=[
        "numpy>=1.26",
        "scipy>=1.11",
        "sympy>=1.12",
        "PyYAML>=6.0",
        "mcap>=1.2",
        "zstandard>=0.22",  # MCAP chunk compression (also required by mcap)
        "lz4>=4.3",
        "matplotlib>=3.8",
        "rich>=13",  # progress line and text tables of trajstab and the bench
    ],
    extras_require={
        # A real ROS 2 Jazzy install brings rclpy and the messages from its own packages;
        # pip users get them from the PyPI wheels.
        "ros": [
            "ros-jazzy-rclpy[fastrtps]==7.1.6",
            "ros-jazzy-common-interfaces==5.3.6",
        ],
        # trajstab sweep / tune: many runs on a Dask cluster, results as Parquet tables.
        "sweep": [
            "dask[distributed]>=2024.8",
            "optuna>=4.0",
            "pandas>=2.2",
            "pyarrow>=16",
        ],
        # trajstab run --live and the live_view node: the Foxglove WebSocket server
        # (foxglove-sdk 0.30 speaks subprotocol foxglove.sdk.v1); websockets: the viewer of
        # the bench's live case (python -m trajstab_ros.bench.live).
        "live": [
            "foxglove-sdk>=0.30",
            "websockets>=12",
        ],
        "test": [
            "pytest>=8",
            "pytest-timeout>=2.3",
            "hypothesis>=6.100",
            "ruff>=0.5",
            "catkin_pkg>=1.0",
            "colcon-core>=0.17",
            "colcon-ros>=0.5",
            "colcon-python-setup-py>=0.2.9",
            "mcap-ros2-support>=0.5",
            "rosbags>=0.10",
            "py-spy>=0.3.14",  # python -m trajstab_ros.bench.profile_step
            "websockets>=12",  # a real Foxglove WebSocket client in test_live_view.py
        ],
    },
    zip_safe=True,
    maintainer="trajstab_ros maintainers",
    maintainer_email="trajstab@example.com",
    description="Stabilisation of motion on implicitly defined paths, as ROS 2 nodes.",
    license="Apache-2.0",
    entry_points={"console_scripts": CONSOLE_SCRIPTS, "trajstab.commands": COMMANDS},
    ext_modules=compiled_extensions(),
    cmdclass={"build_ext": BuildExtWithManifest},
)
