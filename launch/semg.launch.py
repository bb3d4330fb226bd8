"""The sEMG side: emg_publisher + stiffness_estimator, in real time.

  ros2 launch dmp_impedance semg.launch.py seed:=0 profile:= calibration:= namespace:=

The node set, its parameter files and which argument feeds which parameter are the table
dmp_impedance.experiment.setups.SETUPS["semg"] (docs/ROS_INTERFACE.md#launch-files); the same set
runs without ROS launch as `dmp-impedance up semg`.
"""
from pathlib import Path

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, OpaqueFunction
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node

from dmp_impedance.experiment.setups import PACKAGE, SETUPS

SETUP = SETUPS["semg"]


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
