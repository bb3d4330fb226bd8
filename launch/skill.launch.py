"""Executing a skill: dmp_planner with a model and a goal file (start it with the ~/start service).

  ros2 launch dmp_impedance skill.launch.py model:=model.yaml goal:=cut_hard autostart:=false namespace:=

The node set, its parameter files and which argument feeds which parameter are the table
dmp_impedance.experiment.setups.SETUPS["skill"] (docs/ROS_INTERFACE.md#launch-files); the same set
runs without ROS launch as `dmp-impedance up skill`.
"""
from dmp_impedance.experiment.launch_description import launch_description


def generate_launch_description():
    return launch_description("skill")
