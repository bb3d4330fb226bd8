# teleop_demonstrator: the demonstrated vertical cut (base frame, m, s).
teleop_demonstrator:
  ros__parameters:
    x: 0.65
    y: 0.60
    z_start: 0.10
    z_end: -0.07
    duration: 9.0
    t_rest: 1.0
    rate: 100.0
    speed_ratio: 1.0
    start_topic: /emg/raw   # start on the first sEMG chunk ("" = at once)
    hold: 0.5
    lockstep: false                 # deterministic lockstep with fake_baxter (docs/LOCKSTEP.md)
    lockstep_upstream: emg_publisher  # lockstep: the peer that publishes start_topic
