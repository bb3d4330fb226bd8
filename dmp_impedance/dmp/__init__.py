"""Dynamic movement primitives for joint trajectories and stiffness on one shared phase (no ROS).

Modules, from the bottom up: :mod:`.validation` (argument checks), :mod:`.basis` (normalised
Gaussian basis over the phase), :mod:`.discretization` (exact first-order-hold step),
:mod:`.online` (preallocated online state), :mod:`.model_file` (versioned YAML),
:mod:`.dmp` (the transformation system :class:`~dmp_impedance.dmp.dmp.DMP`), :mod:`.impedance_dmp`
(trajectory + stiffness skill :class:`~dmp_impedance.dmp.impedance_dmp.ImpedanceDMP`).
"""
