# A short guiding run away from the workspace boundary: grip, draw a triangle, hold, let go.
# From the default start pose (q = 0, 1.2 rad: tool at 0.425, 0.256 m) the tool stays
# between r = 0.40 and 0.50 m, far from the singular circle (0.6 m) and the joint zones.
name: guide
start_delay: 0.4     # s: grip after the force sensor has tared (0.2 s)
hand_speed: 0.08     # m/s, a comfortable teaching speed
hold: 0.5            # s at the last waypoint
waypoints:           # offsets from the starting tool point [m]
  - [-0.06, 0.06]
  - [-0.12, 0.0]
  - [0.0, 0.0]
