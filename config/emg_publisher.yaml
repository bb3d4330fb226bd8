# Parameters of emg_publisher (`emg_publisher --help` describes each one).
emg_publisher:
  ros__parameters:
    # where samples come from one of synthetic, file, lsl
    source: synthetic
    # sample rate (synthetic; file source: used when the file has none) [Hz] range [50.0, 100000.0]
    sample_rate_hz: 2000.0
    # samples per published chunk range [1, 10000]
    chunk_size: 20
    # channels (synthetic source) range [1, 64]
    n_channels: 4
    # channel names, comma separated (empty: biceps, triceps, forearm_flexor, forearm_extensor for 4 channels, else ch0..)
    channel_names: ''
    # antagonistic channel groups announced to receivers, e.g. '0-1,2-3' (empty: consecutive pairs)
    pairs: ''
    # sample units
    units: mV
    # random seed of the synthetic source range [0, inf]
    seed: 0
    # activation profile breakpoints [s] range [0.0, inf]
    profile_times: [0.0, 3.0, 5.0, 9.0, 11.0, 14.0]
    # co-contraction level at each breakpoint (linear in between), shared by all channels range [0.0, 1.0]
    profile_levels: [0.05, 0.05, 0.65, 0.65, 0.05, 0.05]
    # repeat the profile (period = last breakpoint time)
    profile_loop: true
    # CSV activation profile (t, level or t, one level per channel); overrides profile_times/levels
    profile_file: ''
    # per-channel activation gain, comma separated (empty: 1)
    channel_gains: ''
    # RMS of the sEMG carrier at activation 0 [units] range [0.0, inf]
    rest_amplitude: 0.01
    # RMS of the sEMG carrier at activation 1 [units] range [0.0, inf]
    max_amplitude: 1.0
    # white noise floor RMS [units] range [0.0, inf]
    noise_floor: 0.002
    # DC offset [units]
    offset: 0.0
    # power-line frequency [Hz] range [1.0, 1000.0]
    line_noise_hz: 50.0
    # power-line noise amplitude (0 = off) [units] range [0.0, inf]
    line_noise_amplitude: 0.0
    # number of line harmonics (amplitude 1/h) range [1, 10]
    line_noise_harmonics: 1
    # baseline wander amplitude (0 = off) [units] range [0.0, inf]
    baseline_amplitude: 0.0
    # baseline wander frequency [Hz] range [0.01, 20.0]
    baseline_hz: 1.0
    # mean rate of motion artefacts (0 = off) [1/s] range [0.0, 100.0]
    artefact_rate_hz: 0.0
    # motion artefact step amplitude [units] range [0.0, inf]
    artefact_amplitude: 2.0
    # clip samples to +-clip_level (0 = off); announced as full_scale [units] range [0.0, inf]
    clip_level: 0.0
    # sensor full scale announced to receivers (0: clip_level) [units] range [0.0, inf]
    full_scale: 0.0
    # recording to replay (.csv with header [t,]names, .npy, .npz)
    file_path: ''
    # loop the recording
    file_loop: true
    # late chunks sent at once after a stall; older ones are skipped range [1, 100000]
    max_burst_chunks: 50
    # header.frame_id of the chunks
    frame_id: emg
    # start streaming only once this many /emg/raw subscribers matched (0 = start at once) range [0, 100]
    wait_for_subscribers: 0
    # LSL source (docs/SEMG.md#lsl-real-amplifiers): the stream to resolve (empty: any name / type / source_id)
    lsl_name: ''
    lsl_type: EMG
    lsl_source_id: ''
    # a search is logged after this long; a stream silent for twice this (>= 1 s) is lost [s] range [0.05, 60.0]
    lsl_timeout_s: 1.0
    # stream channels to publish in output order, by 0-based index or by label (empty: all)
    lsl_channels: []
    lsl_channel_labels: []
    # factor applied to every sample
    lsl_scale: 1.0
    # liblsl dejitters the stamps
    lsl_dejitter: true
    # discovery scope: one of machine, link, site, organization, global
    lsl_scope: site
    # deterministic lockstep with fake_baxter (docs/LOCKSTEP.md): paced by the joint-state ticks
    lockstep: false
