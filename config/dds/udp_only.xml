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
    </rtps>
  </participant>
  <!-- Reliable writers: heartbeat every 50 ms (Fast DDS default: 3 s). A reader asks for a lost
       sample only after a heartbeat, and delivers in order, so with the default a single lost
       UDP datagram can stall a 200 Hz stream for up to 3 s; 50 ms keeps repairs well inside the
       bridge's 0.1 s watchdog. Costs one small datagram per writer and 50 ms. -->
  <data_writer profile_name="dmp_impedance_writer" is_default_profile="true">
    <times>
      <initialHeartbeatDelay><sec>0</sec><nanosec>5000000</nanosec></initialHeartbeatDelay>
      <heartbeatPeriod><sec>0</sec><nanosec>50000000</nanosec></heartbeatPeriod>
      <nackResponseDelay><sec>0</sec><nanosec>0</nanosec></nackResponseDelay>
    </times>
  </data_writer>
  <data_reader profile_name="dmp_impedance_reader" is_default_profile="true">
    <times>
      <heartbeatResponseDelay><sec>0</sec><nanosec>0</nanosec></heartbeatResponseDelay>
    </times>
  </data_reader>
</profiles>
