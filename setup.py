"""ament_python build script for dmp_impedance.

`colcon build` runs this with setuptools; setup.cfg sends the console scripts to
`<prefix>/lib/dmp_impedance/`, where `ros2 run dmp_impedance <exe>` looks for them.
`pip install -e .` (the README's virtual environment) uses the same entry points.
"""
from glob import glob

from setuptools import find_packages, setup

PACKAGE = "dmp_impedance"

# Every executable of the package: `ros2 run dmp_impedance <name>` on a ROS 2 install.
CONSOLE_SCRIPTS = [
    "dmp-impedance = dmp_impedance.cli:main",
    "dmp_planner = dmp_impedance.nodes.dmp_planner:main",
    "impedance_bridge = dmp_impedance.nodes.impedance_bridge:main",
    "teleop_demonstrator = dmp_impedance.nodes.teleop_demonstrator:main",
    "emg_publisher = dmp_impedance.nodes.emg_publisher:main",
    "stiffness_estimator = dmp_impedance.nodes.stiffness_estimator:main",
    "bag_recorder = dmp_impedance.nodes.bag_recorder:main",
    "bag_player = dmp_impedance.nodes.bag_player:main",
    "fake_baxter = dmp_impedance.nodes.fake_baxter:main",
]

setup(
    name=PACKAGE,
    version="0.1.0",
    packages=find_packages(exclude=["test", "test.*", "benchmarks"]),
    data_files=[
        ("share/ament_index/resource_index/packages", [f"resource/{PACKAGE}"]),
        (f"share/{PACKAGE}", ["package.xml"]),
        (f"share/{PACKAGE}/config", sorted(glob("config/*.yaml"))),
        (f"share/{PACKAGE}/config/goals", sorted(glob("config/goals/*.yaml"))),
        (f"share/{PACKAGE}/config/objects", sorted(glob("config/objects/*.yaml"))),
        (f"share/{PACKAGE}/config/dds", sorted(glob("config/dds/*.xml"))),
        (f"share/{PACKAGE}/config/foxglove", sorted(glob("config/foxglove/*.json"))),
        # `ros2 launch dmp_impedance <setup>.launch.py` (the node sets: dmp_impedance/experiment/setups.py)
        (f"share/{PACKAGE}/launch", sorted(glob("launch/*.launch.py"))),
    ],
    install_requires=["setuptools"],
    zip_safe=True,
    maintainer="dmp_impedance developers",
    maintainer_email="dmp-impedance@example.org",
    description="Variable-impedance skills from sEMG demonstrations with phase-synchronised DMPs",
    license="Apache-2.0",
    tests_require=["pytest"],
    entry_points={"console_scripts": CONSOLE_SCRIPTS},
)
