# The new, firmer object of the generalization trials (paper Fig. 5). Base frame, SI units.
# Material class: mild cheddar (firm). Every material value is the cited figure of that class
# (tags as in shared/reference/cutting.md: [V] read in the source, [V2] quoted by a second source,
# [R] literature value not checked against the original, [E] estimate); none was solved for an
# outcome. What these values imply (derived by dmp_impedance.task):
#   flank pressure p_c = E t_b / (2 a) = 2.83 kPa; edge stiffness k_e = E w = 11.3 kN/m;
#   resistance R(d) = G_c w + mu 2 p_c w d = 0.5 N + 0.283 N/mm x depth -> 14.6 N at 50 mm,
#   inside the 5-30 N (friction dominated) reported for knife-cutting cheddar (cutting.md sec. 0).
version: 2
name: hard_object
description: mild-cheddar block, firmer and thicker than the demonstration's gelatin
block:
  center_xy: [0.65, 0.60]     # m
  size_xy: [0.10, 0.08]       # m, 100 mm along the knife edge (x) x 80 mm across the kerf (y)
  bottom_z: -0.01             # m
  thickness: 0.05             # m  -> top at z = 0.04
material:
  material_class: "mild cheddar"
  young_modulus: 1.13e5       # Pa, E of mild cheddar, 113 +- 10 kPa (J. Nutr. Food Sci. 2:136, Table 4,
                              #   crosshead 3.75 mm/min) [V]
  toughness: 5.0              # J/m^2, G_c of cheddar: "order 1-20 J/m^2, rising with rate"
                              #   (Charalambides et al., J. Mater. Sci. 1995, SENB) [R]; the slow-rate
                              #   end of that range, as the rate term below raises it with speed
  toughness_rate_exponent: 0.5        # -, assumed as gelatine's (Forte 2015) [E]: cheddar's toughness
                                      #   rises with rate [R], its exponent was not found
  toughness_rate_reference: 1.6667e-4 # m/s, 10 mm/min [E]
  friction_coefficient: 0.5   # -, DiSECt's prior default sdf_mu 0.5 (range 0.45-1.0) [V]; potato 0.6
                              #   (Jamdagni & Jia, IROS 2019) [V2]
  damping_time: 0.005         # s, Kelvin-Voigt time of the kerf contact springs [E]
knife:
  blade_thickness: 0.002      # m, t_b: spine of the "YBJ" knife of DiSECt (cutting/knife.py) [V]
reference_motion:             # the demonstrated cut (same as demo_object.yaml)
  xy: [0.65, 0.60]
  start_z: 0.10
  end_z: -0.07
  duration: 7.0
