"""The robot side, no ROS: Baxter's left-arm model (:mod:`.baxter`), the 1 kHz integrator and
joint controller (:mod:`.physics`), the cutting task's contact mechanics (:mod:`.task`), the
indicator -> joint stiffness mapping (:mod:`.stiffness_map`) and the joint impedance law of the
bridge (:mod:`.impedance`).
"""
