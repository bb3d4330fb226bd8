<?xml version="1.0" encoding="UTF-8" ?>
<!--
  Fast DDS profile for dmp_impedance across hosts: UDPv4 only.

  The built-in transports (UDPv4 + shared memory) are switched off and one UDPv4 transport is
  declared instead, so that nodes on the same machine but in different network namespaces (or
  containers) talk over the network path (here: a veth pair) instead of through /dev/shm.
  Use it with:  export FASTRTPS_DEFAULT_PROFILES_FILE=/path/to/config/dds/udp_only.xml
  (ROS_AUTOMATIC_DISCOVERY_RANGE=SUBNET and the same ROS_DOMAIN_ID on every host).
  Discovery: SPDP over multicast 239.255.0.1 (port 7400 + 250 * domain), user traffic over
  unicast (7410 + 250 * domain + 2 * participant id, ...). Add <initialPeersList> locators (or
  set ROS_STATIC_PEERS) where multicast is filtered.
-->
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <transport_descriptors>
    <transport_descriptor>
      <transport_id>dmp_udpv4</transport_id>
      <type>UDPv4</type>
      <!-- 64 KiB datagrams at most; sEMG chunks and joint states are far below -->
      <maxMessageSize>65500</maxMessageSize>
    </transport_descriptor>
  </transport_descriptors>
  <participant profile_name="dmp_impedance_udp_only" is_default_profile="true">
    <rtps>
      <userTransports>
        <transport_id>dmp_udpv4</transport_id>
      </userTransports>
      <useBuiltinTransports>false</useBuiltinTransports>
      <builtin>
        <discovery_config>
          <!-- a participant announcement every 0.5 s, as in dmp_impedance.xml (see there why) -->
          <leaseAnnouncement><sec>0</sec><nanosec>500000000</nanosec></leaseAnnouncement>
        </discovery_config>
      </builtin>
    </rtps>
  </participant>
  <!-- Reliable writers and readers: the times of dmp_impedance.xml (heartbeat every 5 ms, no
       response delays; see there why). -->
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
