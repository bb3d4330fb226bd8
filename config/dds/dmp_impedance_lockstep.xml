<?xml version="1.0" encoding="UTF-8" ?>
<!--
  Fast DDS profile of the processes of a lockstep run (dmp_impedance.experiment: the children of
  `dmp-impedance demo` without realtime; docs/LOCKSTEP.md). It is config/dds/dmp_impedance.xml
  (read that file for every value) with one change: the writer heartbeat period is 50 ms instead
  of 5 ms (test_lockstep.py checks that nothing else differs).

  Why: in lockstep no message is late, the simulation waits for it, so the heartbeat bounds no
  control stall; what it costs is CPU and wake-ups on the critical path. A writer with
  unacknowledged samples sends one heartbeat per matched reliable remote reader per period, and
  the reader answers with an acknack: with ~10 recorded streams of the trial's loop process that is
  about two heartbeats and two acknacks per 1 ms step at 5 ms, each a wake-up of the recorder's
  shared-memory listener and of the loop's (measured, benchmarks/LOCKSTEP_RESULTS.md session 11).
  At 50 ms a 1 kHz writer has ~100 unacknowledged samples at most between two heartbeats, a tenth
  of the lockstep history depth (keep-last 1000), and a sample whose first delivery failed is
  repaired within 50 ms. A trial's bag is still complete to its end: every node with a recorded
  stream waits in its close until every reliable subscriber acknowledged its samples
  (ParamNode.wait_for_acks), which takes at most one heartbeat period longer.
-->
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <participant profile_name="dmp_impedance_participant" is_default_profile="true">
    <rtps>
      <builtin>
        <discovery_config>
          <!-- a participant announcement every 0.5 s, as in dmp_impedance.xml (see there why) -->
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
      <heartbeatPeriod><sec>0</sec><nanosec>50000000</nanosec></heartbeatPeriod>   <!-- 5 ms in dmp_impedance.xml -->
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
