# What `leadthrough check-stability` requires of every gains file (docs/stability.md).
# Kept apart from the gains on purpose: a gains file cannot lower its own bar.
# Units: SI (N/m, N*s/m, kg, s); margins in dB and degrees.

servo:                       # loop-at-a-time servo loop of each joint, at the plant rate
  gain_margin_db: 6.0
  phase_margin_deg: 45.0
  disk_margin: 0.4           # balanced disk margin alpha

hand:                        # the hand-guiding loop, broken at the measured force (2 x 2)
  gain_margin_db: 6.0
  # The operator's arm against the paper's admittance (M_d = 25 kg, B_d = 125 N*s/m) is a
  # mass-spring-damper M s^2 + (B_d + B_h) s + K_h: at K_h = 3000 N/m its damping ratio is
  # about 0.25 and even the ideal continuous loop has a phase margin of ~30 deg, so 45 deg
  # would reject the paper's Table 2 impedance. 25 deg (closed-loop damping ratio ~0.2: the
  # hand mode's overshoot stays below ~50 %) still catches a loss of a few degrees from the
  # force filter, the chain timing or the servo.
  phase_margin_deg: 25.0
  disk_margin: 0.4

delay_margin_factor: 2.0     # every loop: delay margin >= 2 x its declared transport latency,
delay_margin_min_samples: 1  # and never below one period of its own rate (>= 1 enforced)

operator:                    # the operator's arm at the handle [assumption], from hand-impedance
  # measurements in maintained posture (Tsuji et al. 1995, IEEE SMC 25(1); Dolan et al. 1993):
  # stiffness 0.2-1 kN/m relaxed, rising several-fold when the arm is tensed; viscosity
  # 5-30 N*s/m; effective mass at the hand 0.5-2.5 kg.
  stiffness: {low: 0.0, high: 3000.0}   # N/m: a tensed arm
  damping: {low: 10.0, high: 30.0}      # N*s/m
  mass: {low: 0.0, high: 2.0}           # kg: moves with the handle, adds to the robot's inertia
  stiffness_points: 3

configurations: 5            # elbow angles per loop family (servo: 2 x this - 1)
directions: 6                # loop-at-a-time directions of the hand loop (30 deg apart)
frequency_points: 1500       # hand loop response samples, 0.01 rad/s to the chain's Nyquist frequency

hold_resume:                 # the link watchdog's hold and resume under the operator's hand
  # Closed-loop runs of the real cores against the FMU (docs/stability.md, section 5): the hand
  # (the operator stiffnesses above but zero, at the lowest damping) guides at each speed, the
  # hand chain stalls (process: the impedance process stops; link: its setpoints are lost), the
  # controller holds the arm and guiding resumes by itself.
  speeds: [0.01, 0.05, 0.2]  # m/s: fine positioning (a setpoint from before the hold still lies
                             # within resume_tolerance of the held pose), moderate, near the limit
  stalls: [0.04, 0.06, 0.09] # s: each past hold_after, the longest within brake_after
  kinds: [process, link]
  jump_max: 0.001            # m at the tool: the reference starts where the arm is
  speed_max: 0.25            # m/s at the tool: the reduced hand-guiding speed (ISO 10218-1)
  settle: 0.3                # s after the resume the speed is watched
