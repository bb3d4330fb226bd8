"""dmp_impedance: variable-impedance skills learned from sEMG demonstrations.

Core modules (no rclpy import): :mod:`dmp` (trajectory + stiffness DMP), :mod:`emg`,
:mod:`baxter`, :mod:`impedance`, :mod:`task`, :mod:`bag`. ROS 2 nodes live in
:mod:`dmp_impedance.nodes`; the user command is :mod:`dmp_impedance.cli`.
"""

__version__ = "0.1.0"
