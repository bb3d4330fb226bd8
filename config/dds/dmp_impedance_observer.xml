<?xml version="1.0" encoding="UTF-8" ?>
<!--
  Fast DDS profile of the experiment process of `dmp-impedance demo` (its Observer's participant:
  dmp_impedance/experiment/observer.py), unless the user chose a profiles file. It is
  config/dds/dmp_impedance.xml (read that file for every endpoint value; test_demo_inputs.py checks
  that they are the same) with one addition: the participant announces itself every 0.2 s instead
  of Fast DDS's default 3 s.

  Why: the demonstration starts its four nodes at once. In most runs this process, created before
  them, saw one of them (fake_baxter, or later emg_publisher) only at the next periodic
  announcement, 2-3 s after the node was up, while the nodes saw each other at once
  (benchmarks/LOCKSTEP_RESULTS.md, session 14): the initial announcements between the two were
  lost. With 0.2 s the robot's first state reached this process 1.0-1.2 s after the start in 4 of
  4 runs (3.3-4 s before). The cost: one participant announcement (a few hundred bytes) to each
  peer every 0.2 s, from this one process.
-->
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <participant profile_name="dmp_impedance_observer" is_default_profile="true">
    <rtps>
      <builtin>
        <discovery_config>
          <leaseAnnouncement><sec>0</sec><nanosec>200000000</nanosec></leaseAnnouncement>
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
