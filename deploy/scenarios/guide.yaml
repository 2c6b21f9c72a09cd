# A short guiding run: grip, pull the tool 8 cm along +x and back up along +y, hold, let go.
name: guide
start_delay: 0.4     # s: grip after the force sensor has tared (0.2 s)
hand_speed: 0.08     # m/s, a comfortable teaching speed
hold: 0.5            # s at the last waypoint
waypoints:           # offsets from the starting tool point [m]
  - [0.08, 0.0]
  - [0.08, 0.08]
