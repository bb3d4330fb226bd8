# Demonstration object of the cutting task (dmp_impedance.task, loaded by fake_baxter's
# `task_object` parameter). Plain data file, not a ROS parameter file. Base frame, SI units.
# Material class: gelatin gel, 10 % w/w (soft). Every value below is taken from the literature
# at its cited figure (tags as in shared/reference/cutting.md: [V] read in the source, [V2] quoted
# by a second source, [R] literature value not checked against the original, [E] estimate); none
# was solved for an outcome. What these values imply (derived by dmp_impedance.task):
#   flank pressure p_c = E t_b / (2 a) = 1.08 kPa; edge stiffness k_e = E w = 4.3 kN/m;
#   resistance R(d) = G_c w + mu 2 p_c w d = 0.11 N + 0.108 N/mm x depth -> 4.4 N at 40 mm,
#   inside the 0.5-5 N reported for knife-cutting gelatin (cutting.md sec. 0, [E]).
version: 2
name: demo_object
description: gelatin block (10 % w/w) used for the demonstration
block:
  center_xy: [0.65, 0.60]     # m, footprint centre on the knife line (x = 0.65, y = 0.60)
  size_xy: [0.10, 0.08]       # m, 100 mm along the knife edge (x) x 80 mm across the kerf (y)
  bottom_z: -0.01             # m, the block rests on two supports; the cut line below is free
  thickness: 0.04             # m  -> top at z = 0.03
material:
  material_class: "gelatin gel 10 % w/w"
  young_modulus: 4.3e4        # Pa, E: DiSECt's calibrated jello (examples/config/ansys_cylinder_jello.json,
                              #   E = 4.3e4 Pa, nu = 0.49) [V]
  toughness: 1.1              # J/m^2, G_c of 10 % w/w gelatine by wire cutting, constant up to
                              #   10 mm/min (Forte et al., Food Hydrocolloids 2015) [V]
  toughness_rate_exponent: 0.5        # -, log G_c vs log rate slope above 10 mm/min (Forte 2015) [V]
  toughness_rate_reference: 1.6667e-4 # m/s, 10 mm/min (Forte 2015) [V]
  friction_coefficient: 0.5   # -, knife-object contact sdf_mu of DiSECt's jello config [V] (gels are
                              #   adhesion-dominated; Coulomb friction is small because p_c is small)
  damping_time: 0.005         # s, Kelvin-Voigt time of the kerf contact springs [E]
knife:
  blade_thickness: 0.002      # m, t_b: spine of the "YBJ" knife of DiSECt (cutting/knife.py) [V]
# The demonstrated cut (dmp_impedance.task.reference_cut): knife vertical, tip straight down
# along z at xy, minimum-jerk from start_z to end_z in `duration` s, 6 cm past the block bottom.
reference_motion:
  xy: [0.65, 0.60]            # m
  start_z: 0.10               # m
  end_z: -0.07                # m
  duration: 7.0               # s
