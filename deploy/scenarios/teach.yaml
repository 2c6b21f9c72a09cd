# Teaching by demonstration: the operator guides the tool along a small pick-and-place path in
# the middle of the workspace (kappa > 0.25, joints far from their zones), holds, lets go.
# `leadthrough teach` records it; `leadthrough replay` plays the taught path back.
name: teach
description: the operator teaches a pick-and-place path
behaviour: scripted
q0_deg: [-23.44, 79.93]     # tool at (0.45, 0.10) m: kappa 0.33, joints far from their zones
duration: 8.5               # s of plant time
start_delay: 0.4            # s
hand_speed: 0.10            # m/s
hand_accel: 0.4             # m/s^2
hold: 0.5                   # s at the last point before letting go
moves:                      # base-frame points [m]; the tool stays between r = 0.40 and 0.50 m
  - {at: [0.50, 0.02], pause: 0.3, label: approach}
  - {at: [0.46, -0.10], pause: 0.3, label: pick}
  - {at: [0.40, -0.06], label: carry}
  - {at: [0.42, 0.12], pause: 0.3, label: place}
  - {at: [0.45, 0.10], label: home}
