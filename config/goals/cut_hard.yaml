# Generalisation goal for dmp_planner (also read by `dmp-impedance generalize --params`).
# Stiffness indicator goal 0.9 (second generalised goal in the paper's Fig. 5); joints and duration as demonstrated.
dmp_planner:
  ros__parameters:
    goal_label: "p=0.9"
    stiffness_goal: [0.9]   # indicator p (one value) or one N*m/rad value per joint
    joint_goal: []          # rad, 7 values for left_s0..left_w2; [] = demonstrated goal
    tau: 0.0                # s; 0.0 = demonstrated duration
