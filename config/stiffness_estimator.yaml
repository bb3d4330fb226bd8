# Parameters of stiffness_estimator (`stiffness_estimator --help` describes each one).
stiffness_estimator:
  ros__parameters:
    # stream sample rate (0: from /emg/raw/info) [Hz] range [0.0, 100000.0]
    sample_rate_hz: 0.0
    # stream channel names, comma separated (empty: from /emg/raw/info)
    channel_names: ''
    # antagonistic channel groups, e.g. '0-1,2-3' (empty: from info, else consecutive pairs)
    pairs: ''
    # co-contraction index of a group: mean of its activations or their min one of mean, min
    method: mean
    # weight of each group in p, comma separated (empty: equal)
    weights: ''
    # calibration YAML from `dmp-impedance calibrate` (empty: defaults, warned)
    calibration_file: ''
    # rest envelope level used without calibration (the synthetic emg_publisher's level at activation 0) [units] range [0.0, inf]
    default_rest_level: 0.0078
    # maximal co-contraction envelope level used without calibration (the synthetic level at activation 1, so that p equals the synthetic activation) [units] range [1e-12, inf]
    default_mvc_level: 0.77
    # indicator -> stiffness mapping (empty: config/stiffness_mapping.yaml)
    mapping_file: ''
    # band-pass low edge (high-pass only when fs < 1 kHz) [Hz] range [0.1, inf]
    band_low_hz: 20.0
    # band-pass high edge [Hz] range [1.0, inf]
    band_high_hz: 450.0
    # band-pass Butterworth order range [1, 8]
    bp_order: 4
    # power-line notch (0 = off; 60 in the US) [Hz] range [0.0, inf]
    notch_hz: 50.0
    # notch quality factor range [1.0, 200.0]
    notch_q: 30.0
    # notch the first N multiples of notch_hz range [1, 10]
    notch_harmonics: 1
    # moving-average window after rectification (0 = off) [ms] range [0.0, 2000.0]
    ma_ms: 50.0
    # envelope low-pass cut-off [Hz] range [0.05, 50.0]
    lp_hz: 2.0
    # envelope low-pass Butterworth order range [1, 6]
    lp_order: 2
    # clipping rail (0: the stream info's full_scale; 0 there = no clip check) [units] range [0.0, inf]
    full_scale: 0.0
    # share of a chunk at the rail that flags saturation range [0.0, 1.0]
    clip_fraction: 0.01
    # share of non-finite samples in a chunk that excludes the channel range [0.0, 1.0]
    nonfinite_fraction: 0.05
    # window of the flat-line std test [s] range [0.01, 10.0]
    flat_window_s: 0.2
    # flat line when std < flat_ratio * calibrated rest std range [0.0, 1.0]
    flat_ratio: 0.1
    # flat line when std <= this absolute floor [units] range [0.0, inf]
    flat_min_std: 0.0
    # stamp gap above which the filters reset and warm up [s] range [0.0, 10.0]
    gap_reset_s: 0.1
    # settling time after a reset (K held) [s] range [0.0, 10.0]
    warmup_s: 0.5
    # an excluded channel stays excluded this long after its last bad chunk [s] range [0.0, 60.0]
    invalid_hold_s: 0.5
    # transient events (gaps, drops, clipping) are reported this long [s] range [0.0, 60.0]
    event_hold_s: 1.0
    # no data this long -> STALE, K ramps to k_safe [s] range [0.01, 10.0]
    stale_s: 0.1
    # SCHED_FIFO priority of the chunk thread and the Fast DDS receive threads (0 = normal; needs CAP_SYS_NICE, else warned)
    realtime_priority: 50
    cpu_wakeup_latency_us: 0   # PM QoS request held while running: idle CPUs poll (needs root, else warned); -1 = none
    # publish /emg/envelope chunks
    publish_envelope: true
    # status publication period (also on every state change) [s] range [0.01, 10.0]
    status_period_s: 0.1
    # deterministic lockstep with fake_baxter (docs/LOCKSTEP.md): an observer of the simulation
    lockstep: false
    # lockstep: the node that publishes /emg/raw
    lockstep_upstream: emg_publisher
    # lockstep: how far the simulation may run ahead of the chunks processed [s] range [0.0, 0.9]
    lockstep_lookahead: 0.2
