# impedance_bridge defaults (tau = K (q_d - q) + D (qd_d - qd), Baxter torque mode).
# Every parameter: docs/PARAMETERS.md or `impedance_bridge --help`.
impedance_bridge:
  ros__parameters:
    control_rate: 1000.0    # Hz, wall clock
    mode: plan              # plan: /dmp/stiffness; tele: live /stiffness/joint (tele-impedance)
    damping_ratio: 0.7      # D = 2 zeta sqrt(K M_jj)
    damping: []             # or 7 fixed values [N m s/rad]
    setpoint_timeout: 0.1   # s: older setpoint -> hold position with the mapping's k_safe
    state_timeout: 0.1      # s: older joint states -> stop commanding (robot holds position)
    max_extrapolation: 0.02 # s
    effort_scale: 1.0       # fraction of Baxter's effort limits
    mapping_file: ""        # "" = config/stiffness_mapping.yaml
    output: baxter          # baxter: /robot/limb/left/joint_command; ros2_control: /<controller_name>/commands
    controller_name: effort_controller   # output ros2_control (impedance_bridge_ros2_control.yaml)
    controller_joints: [left_s0, left_s1, left_e0, left_e1, left_w0, left_w1, left_w2]  # the controller's order
    joint_states_topic: /robot/joint_states
    realtime_priority: 50   # 1..99: SCHED_FIFO control thread (needs CAP_SYS_NICE, else warned); 0 = normal
    cpu_wakeup_latency_us: 0   # PM QoS request held while running: idle CPUs poll (needs root, else warned); -1 = none
    status_rate: 10.0       # Hz: /impedance_bridge/status (also on every state change)
    gap_log_threshold: 0.05 # s: input receive gaps longer than this are logged (with their cause)
    lockstep: false         # deterministic lockstep with fake_baxter (docs/LOCKSTEP.md)
    lockstep_upstream: []   # lockstep: peers whose setpoint/stiffness each tick waits for, e.g. [dmp_planner]
