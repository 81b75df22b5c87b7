"""navq: the ament_python package navq_ros, which also installs the pure-Python navq_core.

``pip install .`` (what ``make`` does) puts console scripts in ``bin/`` and ignores
setup.cfg, so the ROS executables are also installed as small wrapper files under
``lib/navq_ros/`` through data_files: ``ros2 run navq_ros <node>`` finds them there.
"""

from pathlib import Path

from setuptools import find_packages, setup

PACKAGE = "navq_ros"
ROS_EXECUTABLES = sorted(p.name for p in Path("navq_ros/bin").glob("*") if p.is_file())

setup(
    name="navq",
    version="0.1.0",
    description="NavQ foresighted goal-oriented navigation: core library, CLI and ROS 2 nodes",
    packages=find_packages(include=["navq_core", "navq_core.*", "navq_ros", "navq_ros.*"]),
    python_requires=">=3.10",
    data_files=[
        ("share/ament_index/resource_index/packages", [f"resource/{PACKAGE}"]),
        (f"share/{PACKAGE}", ["package.xml"]),
        (f"share/{PACKAGE}/config", sorted(str(p) for p in Path("config").glob("*.yaml"))),
        (f"lib/{PACKAGE}", [f"navq_ros/bin/{name}" for name in ROS_EXECUTABLES]),
    ],
    entry_points={"console_scripts": ["navq = navq_core.cli:main"]},
    zip_safe=False,
)
