# bag_recorder parameters (defaults). Use: bag_recorder --ros-args --params-file config/bag_recorder.yaml
bag_recorder:
  ros__parameters:
    output: ""                 # bag directory to create; "" = ./rosbag2_YYYY_MM_DD-HH_MM_SS
    topics: ["*"]              # exact names or shell patterns, e.g. ["/robot/joint_states", "/emg/*"]
    exclude: ""                # regular expression of topics not to record
    include_hidden: false      # also record hidden topics (a path element starting with "_")
    discovery_period: 0.5      # [s] how often new topics / publishers are looked for
    compression: zstd          # MCAP chunk compression: zstd | lz4 | none
    chunk_size: 1048576        # [B] uncompressed chunk size
    flush_period: 1.0          # [s] close the chunk in progress at least this often (crash loses <= this)
    qos_depth: 60000           # KEEP_LAST depth of the recording subscriptions (2 s at 30 kHz)
    overwrite: false           # replace an existing bag at output
    max_duration: 0.0          # [s] stop and finalize after this long; 0 = until SIGINT/SIGTERM
    max_drain: 1000            # messages taken per subscription wake-up
    batch_period: 0.002        # [s] pause between executor wake-ups (batching)
    lockstep_tick_topic: ""    # lockstep observer: grant after recording this topic ("" = not a peer)
    lockstep_lookahead: 0.2    # [s] lockstep: how far the simulation may run ahead of the recording
