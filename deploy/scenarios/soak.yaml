# Soak: an operator who guides in loops for as long as the run lasts (bench/soak.py). Each loop
# pushes the tool out towards the stretched-arm singularity (the reach circle r = 0.6 m), turns
# back when the arm gets heavy, brings it home, then folds the elbow (joint 2) towards its
# +130 deg end, turns back again and brings it home: one pass through the singular zone and one
# through a joint zone per loop, about 12 s of plant time.
#
# Why these numbers: the start pose and the push are singularity.yaml's (kappa 0.20 at home, the
# singular zone 22 mm deep along the radius). One reaction block serves both zones, so both
# reactive moves go at 0.05 m/s (6.3 N against B_d = 125 N*s/m, below the 10 N threshold in
# free space); at that speed the joint-2 FLC (up to 25 N*m*s/rad, ~330 N*s/m at the tool) makes
# the arm feel heavy a few degrees into its zone (q2 > 105 deg), well before the end stop.
# The way home is unhurried guiding at 0.15 m/s with no reaction (nothing there resists).
name: soak
description: reactive operator guides in loops through the singular zone and the joint-2 zone
behaviour: reactive
q0_deg: [-23.62, 51.88]     # tool at (0.54, 0.00) m: kappa 0.20, joints far from their zones
duration: 600.0             # s of plant time (bench/soak.py sets its own)
repeat: 0                   # the loop over and over until the run ends
start_delay: 0.4            # s: grip after the force sensor has tared (0.2 s)
hand_speed: 0.05            # m/s, careful guiding near a boundary
hand_accel: 0.25            # m/s^2
reaction:
  force_threshold: 10.0     # N, 1.6 x the 6.3 N it takes to move at 0.05 m/s against B_d ...
  force_dwell: 0.10         # s ... for a human reaction time
  lag_ratio: 0.75           # or the arm slows below 3/4 of the hand's speed ...
  lag_dwell: 0.10           # s ... for as long
  grace: 0.6                # s: setting the arm in motion takes effort, not resistance
  back_off: 0.02            # m behind the tool point
  back_off_speed: 0.3       # m/s: easing off is quick
  pause: 0.3                # s
moves:
  - {at: [0.700, 0.000], label: "push towards the reach circle"}      # aims 0.1 m beyond r = 0.6 m
  - {at: [0.540, 0.000], speed: 0.15, react: false, pause: 0.3, label: home}
  - {joints_deg: [-23.62, 145.0], label: "fold joint 2 towards +130 deg"}  # aims past the range
  - {joints_deg: [-23.62, 51.88], speed: 0.15, react: false, pause: 0.3, label: home}
