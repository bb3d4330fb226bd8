<?xml version="1.0" encoding="UTF-8" ?>
<!--
  Fast DDS profile of dmp_impedance (the default of every node, test and demo run).

  Every executable of the package sets FASTRTPS_DEFAULT_PROFILES_FILE to this file when neither
  it nor FASTDDS_DEFAULT_PROFILES_FILE is set (dmp_impedance/nodes/runtime.py, experiment/run.py and
  the test fixtures; set your own file, or an empty value, to override). Transports are Fast DDS's
  built-in ones (shared memory + UDPv4); for nodes in different network namespaces or on other
  hosts use udp_only.xml, which has the same times.

  Why: a RELIABLE reader delivers in order, so after one lost datagram (a shared-memory port or
  UDP socket buffer that overflowed while the receiving process was starved) it holds every later
  sample back until the lost one is repaired. It asks for the repair only after a HEARTBEAT, which
  Fast DDS sends every 3 s by default, or piggybacked once the writer's history (keep-last 50) is
  full of unacknowledged samples: a 100 Hz stream stalled ~0.5 s, a 200 Hz stream ~0.25 s
  (measured: benchmarks/DDS_LOSS_RESULTS.md). With a 5 ms heartbeat and no response delays the
  repair comes within ~one 200 Hz control period (5 ms) of the next heartbeat. The cost: while a
  writer has unacknowledged samples, one small HEARTBEAT datagram per matched reliable reader every
  5 ms. (The control path is subscribed best-effort anyway: there a loss is simply the next sample
  5-10 ms later; this profile bounds the stall of what must stay reliable: bags, status, services.)

  Participant announcements every 0.5 s (Fast DDS's default: 3 s). A participant that another
  one learns of late is answered only at that one's next periodic announcement: a node started
  beside running ones, a `ros2 param` call, a test's probe, the demo's own process. With 3 s the
  tests that start nodes and call them waited for it nearly every time; each module alone,
  alternated (benchmarks/REALTIME_RESULTS.md, session 15), 3 s / 1 s / 0.5 s / 0.2 s:
  test_ros_cli 26.6-27.8 / 16.8 / 12.3 / 11.9-13.7 s, test_launch_files 18.9-22.0 / 14.0 / 10.5 /
  10.0-12.7 s, test_command_ownership 10.8-11.0 / 9.3 / 8.3 / 7.4-8.4 s: the wait follows the
  period. The cost is CPU in every participant, for each peer: eight idle participants took
  0.85-1.0 / 1.6-1.75 / 3.5-3.8 % of one core in all at 3 s / 0.5 s / 0.2 s. 0.5 s keeps most of
  the gain for a quarter of the 0.2 s cost.

  Resource limits: Fast DDS caps every reader and writer history at 5000 samples by default
  (max_samples), whatever KEEP_LAST depth rmw asks for; rmw_fastrtps does not raise it. A
  bag_recorder subscription of depth 60000 (2 s at 30 kHz) or a deep publisher silently got 5000
  (measured: a reader of depth 20000 that took nothing held 5116 samples; with this limit all
  20000). A full capped history does not drop samples: the publisher's writes slow down instead
  (200-300 us per write against 78 us with this limit, 20000 samples to a reader that took none,
  benchmarks/BAG_RESULTS.md 2026-12-17). The limit only
  raises the cap (200000 samples, twice the recorder's and player's largest qos_depth); memory
  still grows with use (100 samples allocated at first).
-->
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <participant profile_name="dmp_impedance_participant" is_default_profile="true">
    <rtps>
      <builtin>
        <discovery_config>
          <!-- a participant announcement every 0.5 s (Fast DDS: 3 s); see the comment at the top -->
          <leaseAnnouncement><sec>0</sec><nanosec>500000000</nanosec></leaseAnnouncement>
        </discovery_config>
      </builtin>
    </rtps>
  </participant>
  <data_writer profile_name="dmp_impedance_writer" is_default_profile="true">
    <topic>
      <resourceLimitsQos>   <!-- Fast DDS's default caps every history at 5000 samples, whatever its depth -->
        <max_samples>200000</max_samples>
        <max_instances>10</max_instances>
        <max_samples_per_instance>200000</max_samples_per_instance>
        <allocated_samples>100</allocated_samples>
      </resourceLimitsQos>
    </topic>
    <times>
      <initialHeartbeatDelay><sec>0</sec><nanosec>1000000</nanosec></initialHeartbeatDelay>
      <heartbeatPeriod><sec>0</sec><nanosec>5000000</nanosec></heartbeatPeriod>
      <nackResponseDelay><sec>0</sec><nanosec>0</nanosec></nackResponseDelay>
      <nackSupressionDuration><sec>0</sec><nanosec>0</nanosec></nackSupressionDuration>
    </times>
  </data_writer>
  <data_reader profile_name="dmp_impedance_reader" is_default_profile="true">
    <topic>
      <resourceLimitsQos>   <!-- Fast DDS's default caps every history at 5000 samples, whatever its depth -->
        <max_samples>200000</max_samples>
        <max_instances>10</max_instances>
        <max_samples_per_instance>200000</max_samples_per_instance>
        <allocated_samples>100</allocated_samples>
      </resourceLimitsQos>
    </topic>
    <times>
      <initialAcknackDelay><sec>0</sec><nanosec>1000000</nanosec></initialAcknackDelay>
      <heartbeatResponseDelay><sec>0</sec><nanosec>0</nanosec></heartbeatResponseDelay>
    </times>
  </data_reader>
</profiles>
