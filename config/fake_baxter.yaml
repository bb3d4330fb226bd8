# Parameters of the fake_baxter node (simulated Baxter left arm). Every parameter with its
# default; `fake_baxter --help` explains each one.
fake_baxter:
  ros__parameters:
    real_time_factor: 1.0          # sim speed / wall clock (tests and the demo may run faster)
    joint_state_rate_hz: 100.0     # Hz (Baxter's default); /robot/joint_state_publish_rate too
    state_rate_hz: 10.0            # Hz, /robot/state (and on every change)
    publish_clock: true            # /clock for use_sim_time nodes
    clock_period: 0.001            # s of sim time between /clock messages
    command_timeout: 0.2           # s, velocity/torque -> position hold (Baxter default)
    speed_ratio: 0.3               # position-mode speed fraction (Baxter default)
    suppress_timeout: 0.2          # s, gravity-comp suppression lapse
    start_enabled: true            # the real robot starts disabled
    initial_positions: [0.0, -0.55, 0.0, 0.75, 0.0, 1.26, 0.0]   # rad, baxter_interface neutral
    gripper: electric              # electric | none (endpoint left_gripper 0.1577 / 0.025 m past left_hand)
    armature: 0.01                 # kg m^2 reflected rotor inertia per joint
    damping: [0.7, 0.7, 0.7, 0.7, 0.7, 0.7, 0.7]                 # N m s/rad (URDF)
    position_kp: [1500.0, 1500.0, 1000.0, 1000.0, 300.0, 300.0, 200.0]   # N m/rad
    position_kd: [120.0, 120.0, 50.0, 50.0, 8.0, 8.0, 3.0]              # N m s/rad
    wall_stiffness: 5000.0         # N m/rad joint-limit walls
    wall_damping: 20.0             # N m s/rad
    task_object: ""                # "", demo_object, hard_object or a YAML path
    stall_time: 0.5                # s
    steps_per_wake: 20             # at most this many physics steps per thread wake-up
    realtime_priority: 0           # 1..99: SCHED_FIFO physics thread (needs CAP_SYS_NICE)
    cpu_wakeup_latency_us: 0   # PM QoS request held while running: idle CPUs poll (needs root, else warned); -1 = none
    max_lag: 0.1                   # s
    marker_rate: 30.0              # Hz, /robot/markers (0 = off; docs/FAKE_BAXTER.md#markers)
    marker_stiffness_topic: /dmp/stiffness   # joint stiffness behind the ellipsoid in torque mode
    lockstep: false                # deterministic lockstep (docs/LOCKSTEP.md); default real time
    lockstep_peers: []             # lockstep: the nodes that command the robot, e.g. [impedance_bridge]
    lockstep_observers: []         # lockstep: nodes that only must not fall behind, e.g. [bag_recorder]
    lockstep_warn_after: 5.0       # s: a step waiting this long is logged with what it waits for
