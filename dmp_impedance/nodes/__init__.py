"""ROS 2 nodes of dmp_impedance: thin wiring (parameters, QoS, validation) over the core modules."""
