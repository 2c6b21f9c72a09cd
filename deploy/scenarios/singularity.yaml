# Experiment 2 (paper Fig. 13-18): from a home point in the middle of the workspace the operator
# pushes the tool towards the stretched-arm singularity (the reach circle r = 0.6 m) in four
# directions, and turns back each time the arm gets heavy under the hand.
#
# Why these numbers: the singularity FLC's critical zone (kappa 0.12 -> 0.04, elbow 33 -> 11 deg)
# is only 22 mm deep along the radius. The hand is a soft spring (1000 N/m), so a damping rise
# shows in the hand force only after B/K_h ~ 0.3 s; what the operator notices first is the arm
# slowing under the hand. At 0.05 m/s, with a human-like 0.1 s before reacting, that leaves the
# operator enough room to stop before the lower band. Without the supervisor nothing changes
# until the arm is fully stretched and stops dead, which the operator only then feels.
name: singularity
description: reactive operator pushes towards the stretched-arm singularity in 4 directions
behaviour: reactive
q0_deg: [-23.62, 51.88]     # tool at (0.54, 0.00) m: kappa 0.20, joints far from their zones
duration: 15.5              # s of plant time
start_delay: 0.4            # s: grip after the force sensor has tared (0.2 s)
hand_speed: 0.05            # m/s, careful teaching speed near the edge (6.8 N against B_d)
hand_accel: 0.25            # m/s^2
reaction:
  force_threshold: 10.0     # N, 1.5 x the 6.8 N it takes to move at 0.05 m/s against B_d ...
  force_dwell: 0.10         # s ... for a human reaction time
  lag_ratio: 0.75           # or the arm slows below 3/4 of the hand's speed ...
  lag_dwell: 0.10           # s ... for as long
  grace: 0.6                # s: setting the arm in motion takes effort, not resistance
  back_off: 0.02            # m behind the tool point
  back_off_speed: 0.3       # m/s: easing off is quick
  pause: 0.3                # s
moves:                      # each push aims 0.1 m beyond the reach circle
  - {at: [0.700, 0.000], label: "push 1: 0 deg"}
  - {at: [0.540, 0.000], speed: 0.15, react: false, label: home}
  - {at: [0.668, 0.128], label: "push 2: 45 deg"}
  - {at: [0.540, 0.000], speed: 0.15, react: false, label: home}
  - {at: [0.668, -0.128], label: "push 3: -45 deg"}
  - {at: [0.540, 0.000], speed: 0.15, react: false, label: home}
  - {at: [0.621, 0.222], label: "push 4: 70 deg"}
  - {at: [0.540, 0.000], speed: 0.15, react: false, label: home}
