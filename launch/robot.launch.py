"""The robot side: fake_baxter + impedance_bridge, in real time.

  ros2 launch dmp_impedance robot.launch.py object:=hard_object bridge_mode:=plan namespace:=

The node set, its parameter files and which argument feeds which parameter are the table
dmp_impedance.experiment.setups.SETUPS["robot"] (docs/ROS_INTERFACE.md#launch-files); the same set
runs without ROS launch as `dmp-impedance up robot`.
"""
from dmp_impedance.experiment.launch_description import launch_description


def generate_launch_description():
    return launch_description("robot")
