"""The robot side: fake_baxter + impedance_bridge, in real time.

  ros2 launch dmp_impedance robot.launch.py object:=hard_object bridge_mode:=plan namespace:=

The node set, its parameter files and which argument feeds which parameter are the table
dmp_impedance.experiment.setups.SETUPS["robot"] (docs/ROS_INTERFACE.md#launch-files); the same set
runs without ROS launch as `dmp-impedance up robot`.
"""
from pathlib import Path

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, OpaqueFunction
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node

from dmp_impedance.experiment.setups import PACKAGE, SETUPS

SETUP = SETUPS["robot"]


def launch_nodes(context):
    values = {a.name: LaunchConfiguration(a.name).perform(context) for a in SETUP.arguments}
    config_dir = Path(get_package_share_directory(PACKAGE)) / "config"
    return [Node(package=PACKAGE, executable=n.executable, name=n.name, namespace=n.namespace or None,
                 parameters=[n.parameters], output="screen")
            for n in SETUP.resolve(values, config_dir)]


def generate_launch_description():
    return LaunchDescription([
        *(DeclareLaunchArgument(a.name, default_value=a.default, description=a.description, choices=a.choices)
          for a in SETUP.arguments),
        OpaqueFunction(function=launch_nodes),
    ])
