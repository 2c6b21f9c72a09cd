# Experiment 3 (paper Fig. 19-24): the operator swings joint 1 towards its +110 deg end, turns
# back when the arm gets heavy, then folds the elbow (joint 2) towards its +130 deg end and turns
# back again. Both moves aim past the joint range; kappa stays far above its critical zone.
#
# Why these numbers: the joint FLCs add up to 25 N*m*s/rad between +-90 and +-110 deg (joint 1)
# and +-105 and +-130 deg (joint 2). Seen at the tool that is 25 / r^2 ~ 130 N*s/m for joint 1
# (r ~ 0.44 m) and 25 / l2^2 ~ 330 N*s/m for joint 2, on top of B_d = 125 N*s/m: a clear rise
# at a 0.1 m/s hand speed (13 N against B_d).
name: joint_limit
description: reactive operator drives joint 1, then joint 2, towards their ends
behaviour: reactive
q0_deg: [70.0, 85.0]        # kappa 0.40, each joint 20 deg from its zone
duration: 12.0              # s of plant time
start_delay: 0.4            # s
hand_speed: 0.10            # m/s
hand_accel: 0.25            # m/s^2
reaction:
  force_threshold: 18.0     # N, 1.4 x the 13 N it takes to move at 0.1 m/s against B_d ...
  force_dwell: 0.10         # s
  lag_ratio: 0.75
  lag_dwell: 0.10           # s
  grace: 0.6                # s
  back_off: 0.02            # m
  back_off_speed: 0.3       # m/s
  pause: 0.3                # s
moves:
  - {joints_deg: [125.0, 85.0], label: "joint 1 towards +110 deg"}
  - {joints_deg: [70.0, 85.0], speed: 0.2, react: false, label: back}
  - {joints_deg: [70.0, 145.0], label: "joint 2 towards +130 deg"}
  - {joints_deg: [70.0, 85.0], speed: 0.2, react: false, label: back}
