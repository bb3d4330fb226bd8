"""The sEMG side: emg_publisher + stiffness_estimator, in real time.

  ros2 launch dmp_impedance semg.launch.py seed:=0 profile:= calibration:= namespace:=

The node set, its parameter files and which argument feeds which parameter are the table
dmp_impedance.experiment.setups.SETUPS["semg"] (docs/ROS_INTERFACE.md#launch-files); the same set
runs without ROS launch as `dmp-impedance up semg`.
"""
from dmp_impedance.experiment.launch_description import launch_description


def generate_launch_description():
    return launch_description("semg")
