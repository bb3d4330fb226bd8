# dmp_planner defaults. Use: ros2 run dmp_impedance dmp_planner --ros-args
#   --params-file config/dmp_planner.yaml --params-file config/goals/cut_hard.yaml
# (later files override earlier ones). Every parameter: docs/PARAMETERS.md or `dmp_planner --help`.
dmp_planner:
  ros__parameters:
    model_path: ""          # learned model YAML (dmp-impedance train); or set demo_bag instead
    demo_bag: ""            # learn from this demonstration bag at start-up
    model_out: ""           # save the model learned from demo_bag here
    stiffness_topic: /stiffness/indicator
    n_basis: 50
    mapping_file: ""        # "" = config/stiffness_mapping.yaml
    setpoint_rate: 200.0    # Hz
    phase_stop_threshold: 0.2   # rad: tracking error below which the phase runs freely
    phase_stop_gain: 10.0       # 1/rad: tau_eff = tau (1 + gain * max(0, e - threshold))
    state_timeout: 0.5      # s
    autostart: false
    lockstep: false         # deterministic lockstep with fake_baxter (docs/LOCKSTEP.md)
