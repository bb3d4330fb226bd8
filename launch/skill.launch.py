"""Executing a skill: dmp_planner with a model and a goal file (start it with the ~/start service).

  ros2 launch dmp_impedance skill.launch.py model:=model.yaml goal:=cut_hard autostart:=false namespace:=

The node set, its parameter files and which argument feeds which parameter are the table
dmp_impedance.experiment.setups.SETUPS["skill"] (docs/ROS_INTERFACE.md#launch-files); the same set
runs without ROS launch as `dmp-impedance up skill`.
"""
from pathlib import Path

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, OpaqueFunction
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node

from dmp_impedance.experiment.setups import PACKAGE, SETUPS

SETUP = SETUPS["skill"]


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
