# For the link-cut test (tests/test_multihost.py) and to try it by hand: the operator guides the
# tool back and forth; when the arm brakes under the hand (a cut link), they hold on for a while
# (the link comes back meanwhile, and the arm must stay braked: the switch was never released),
# then let go of the enabling switch and press it again, which is what the controller wants
# before guiding resumes (services/position/core.py, GuidingLatch).
name: link_cut
description: guides back and forth; holds on through a cut link, then presses the enabling switch anew
start_delay: 0.4     # s
hand_speed: 0.05     # m/s
hold: 0.2            # s
regrip:
  notice: 1.5        # s braked before letting go: longer than the test's cut (0.5 s) and TCP's recovery
  release: 0.3       # s the switch stays released
  grace: 0.5         # s after pressing it before a brake counts again
waypoints:           # offsets from the starting tool point [m]: 40 s of back and forth
  - [-0.1, 0.0]
  - [0.0, 0.0]
  - [-0.1, 0.0]
  - [0.0, 0.0]
  - [-0.1, 0.0]
  - [0.0, 0.0]
  - [-0.1, 0.0]
  - [0.0, 0.0]
  - [-0.1, 0.0]
  - [0.0, 0.0]
