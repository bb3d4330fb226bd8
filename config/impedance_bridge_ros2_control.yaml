# impedance_bridge for a ros2_control robot: torques to a forward effort controller
# (effort_controllers/JointGroupEffortController) as std_msgs/Float64MultiArray on
# /<controller_name>/commands, joint states from joint_state_broadcaster. Every other parameter
# keeps its default: `impedance_bridge --ros-args --params-file <share>/config/impedance_bridge_ros2_control.yaml`
# What the controller receives on hold, on stale joint states and on stop, and why:
# docs/ROS_INTERFACE.md#on-another-robot-ros2_control-output
impedance_bridge:
  ros__parameters:
    output: ros2_control
    controller_name: effort_controller   # commands on /effort_controller/commands
    # the controller's `joints` parameter, in its order (each a joint the bridge controls)
    controller_joints: [left_s0, left_s1, left_e0, left_e1, left_w0, left_w1, left_w2]
    joint_states_topic: /joint_states    # joint_state_broadcaster (position and velocity needed)
    effort_scale: 0.3                    # start low on a new robot: 30 % of the effort limits
