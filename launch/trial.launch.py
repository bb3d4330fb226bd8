"""One trial of the demo pipeline: fake_baxter + impedance_bridge + dmp_planner + bag_recorder.

  ros2 launch dmp_impedance trial.launch.py model:=model.yaml goal:=cut_hard object:=hard_object \\
      bag:=trial_bag autostart:=false lockstep:=false namespace:=

Real time unless lockstep:=true (the demo's deterministic lockstep, every node on sim time).

The node set, its parameter files and which argument feeds which parameter are the table
dmp_impedance.experiment.setups.SETUPS["trial"] (docs/ROS_INTERFACE.md#launch-files); the same set
runs without ROS launch as `dmp-impedance up trial`.
"""
from dmp_impedance.experiment.launch_description import launch_description


def generate_launch_description():
    return launch_description("trial")
