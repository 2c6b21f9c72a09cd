# A stubborn operator beyond what the motors hold: 250 N into the joint-1 end, the joint-2 end
# and out through the stretched arm. The servo holds 36 / 23 N*m (61 N / 85 N at the tool on the
# longest lever; leadthrough check-limits): each push trips a safety stop before any contact,
# motor and brake hold the arm while the operator leans on it for a second more, then the
# operator lets go, grips again (the fresh press that releases the stop) and guides it back.
name: stubborn_hard
description: stubborn operator pushes 250 N into each joint end and the stretched arm, then guides back
behaviour: stubborn
q0_deg: [70.0, 85.0]        # kappa 0.40, each joint 20 deg from its zone
duration: 24.0              # s of plant time
start_delay: 0.4            # s
hand_speed: 0.25            # m/s: sets off fast (250 N/s through a 1 kN/m grip)
hand_accel: 2.0             # m/s^2
max_force: 250.0            # N: beyond the motors' capacity, within motor + brake (267 / 291 N)
patience: 1.5               # s pushing without progress before going on
regrip:
  notice: 1.0               # s leaning on the locked arm before letting go
  give_up: true             # after gripping again: the next move (back), not the push
moves:
  - {joints_deg: [170.0, 85.0], label: "through the joint-1 end"}
  - {joints_deg: [70.0, 85.0], speed: 0.1, label: back}
  - {joints_deg: [70.0, 179.0], label: "through the joint-2 end"}
  - {joints_deg: [70.0, 85.0], speed: 0.1, label: back}
  - {at: [0.0, 0.95], label: "out through the singularity"}
  - {joints_deg: [70.0, 85.0], speed: 0.1, label: back}
