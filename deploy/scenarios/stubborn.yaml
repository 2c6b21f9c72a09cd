# Experiment 4: a stubborn operator ignores the damping and pushes on through both boundaries:
# joint 1 past its end, the elbow past its end, the arm out to the stretched-arm singularity,
# each for 0.6 s at up to 60 N. Only the safety layer stands in the way: it holds the
# setpoint inside the joint ranges and on the safe side of kappa_min.
name: stubborn_operator
description: stubborn operator pushes through the joint-1 end, the joint-2 end and the singularity
behaviour: stubborn
q0_deg: [70.0, 85.0]        # kappa 0.40, each joint 20 deg from its zone
duration: 18.5              # s of plant time
start_delay: 0.4            # s
hand_speed: 0.15            # m/s, impatient
hand_accel: 0.25            # m/s^2
max_force: 60.0             # N: a hard two-handed push
patience: 0.6               # s pushing without progress before going on
moves:
  - {joints_deg: [125.0, 85.0], label: "through the joint-1 end"}
  - {joints_deg: [70.0, 85.0], speed: 0.2, label: back}
  - {joints_deg: [70.0, 145.0], label: "through the joint-2 end"}
  - {joints_deg: [70.0, 85.0], speed: 0.2, label: back}
  - {at: [0.0, 0.70], label: "out through the singularity"}
  - {joints_deg: [70.0, 85.0], speed: 0.2, label: back}
