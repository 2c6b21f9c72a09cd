# Controller gains and supervisor rule bases for the FUM SCARA.
#   [paper]      taken from the paper;   [assumption] our choice, with the reason beside it.
# Units: SI (kg, N*s/m, N*m/rad, s); joint membership breakpoints are in degrees.

impedance:
  mass: [25.0, 25.0]               # [paper] Table 2, kg (x, y)
  damping: [125.0, 125.0]          # [paper] Table 2, N*s/m (x, y); stiffness 0
  supervisor_enabled: true         # false = conventional impedance control (the baseline)
  dls_epsilon: 0.02                # [assumption] m/rad: J^-1 is damped below this sigma_min
  joint_damping_cartesian_max: 2000.0  # [assumption] N*s/m bound on J^-T B_j J^-1
  max_speed: 0.5                   # [assumption] m/s, reduced hand-guiding speed (ISO 10218-1 style)
  force_deadband: 0.5              # [assumption] N, ~10x the filtered noise: no drift at rest
  force_timeout: 0.020             # s: an older force sample counts as zero force
  damping_timeout: 0.020           # s: an older damping command -> fallback_damping
  fallback_damping: {b_c: 250.0, b_j: [25.0, 25.0]}  # the supervisors' maxima (checked): a silent
                                   # supervisor makes the arm as heavy as it could ever ask for
  safety:
    enabled: true                  # hard layer beyond the paper; off in the baseline
    kappa_min: 0.025               # [assumption] |q2| >= 7 deg; below the FLC's lower band
    kappa_margin_deg: 0.5          # the setpoint stays 0.5 deg of elbow above it: the arm lags the setpoint
    joint_margin_deg: 0.0          # setpoint limit = the joint range itself
    brake_decel: 20.0              # [assumption] rad/s^2, braking towards a bound

supervisor:
  # Singularity FLC (paper Fig. 5-6): input kappa = sigma_min/sigma_max, output x250 -> B_c.
  # Bands [assumption]: lower 0.04 (q2 ~ 11 deg), upper 0.12 (q2 ~ 33 deg). The critical zone
  # starts early enough that, at the reduced speed, 250 N*s/m of extra damping is felt for
  # about 20 deg of elbow travel before the lower band, and ends well inside the usable
  # workspace (kappa = 0.17 at 45 deg) so normal teaching never triggers it.
  singularity:
    gain: 250.0                    # [paper] N*s/m
    sets:
      low:  {shape: ramp_down, points: [0.04, 0.12]}
      high: {shape: ramp_up,   points: [0.04, 0.12]}
    rules:
      - {if: low,  then: 1.0}      # dexterity low  -> damping high
      - {if: high, then: 0.0}      # dexterity high -> damping low
  # Joint FLCs (paper Fig. 7-9): input theta in degrees, output x25 -> B_j.
  # Zones [paper]: extra damping past +-90 deg (joint 1) and +-105 deg (joint 2), full at the range end.
  joints:
    - gain: 25.0                   # [paper] N*m*s/rad
      sets:
        NL: {shape: ramp_down, points: [-110.0, -90.0]}
        M:  {shape: trapezoid, points: [-110.0, -90.0, 90.0, 110.0]}
        PH: {shape: ramp_up,   points: [90.0, 110.0]}
      rules:
        - {if: NL, then: 1.0}
        - {if: M,  then: 0.0}
        - {if: PH, then: 1.0}
    - gain: 25.0                   # [paper] N*m*s/rad
      sets:
        NL: {shape: ramp_down, points: [-130.0, -105.0]}
        M:  {shape: trapezoid, points: [-130.0, -105.0, 105.0, 130.0]}
        PH: {shape: ramp_up,   points: [105.0, 130.0]}
      rules:
        - {if: NL, then: 1.0}
        - {if: M,  then: 0.0}
        - {if: PH, then: 1.0}

position:
  # [assumption] PID per joint, scaled from a 1 kHz reference design (crossover ~100 rad/s)
  # to each joint's worst-case inertia (rotor reflected + max M_ii); verified by check-stability.
  # Retuned by the stability check (issue 6): the first set (kp 6000/900, ki 40000/6000,
  # kd 120/18) had PM 42.6 deg (joint 1) and 45.0 deg (joint 2) at the lowest inertia the joint
  # can see (other joint free) with the 1.6 ms servo delay (1 computation sample + 0.6 ms
  # transport). kp x0.6, ki x0.75, kd x0.9 makes the loops derivative-dominated: PM >= 50 deg over
  # the whole inertia range, crossover 80-140 rad/s (joint 1) and 95-125 rad/s (joint 2).
  joints:
    - {kp: 3600.0, ki: 30000.0, kd: 108.0, tau_d: 0.0008, ff_velocity: 1.0, ff_acceleration: 0.0}
    - {kp: 540.0,  ki: 4500.0,  kd: 16.2,  tau_d: 0.0008, ff_velocity: 0.5, ff_acceleration: 0.0}
  velocity_filter_tau: 0.002       # s
  setpoint_timeout: 0.020          # s: an older setpoint -> hold the measured position

sensor:
  cutoff_hz: 30.0                  # [assumption] each of two first-order stages; hand motion < 5 Hz
  tare_time: 0.2                   # s averaged at start-up as the bias (a time: the same at any chain rate)

stability:
  # Required margins for `leadthrough check-stability` (docs/stability.md).
  gain_margin_db: 6.0              # every loop
  phase_margin_deg: 45.0           # servo loops
  delay_margin_factor: 2.0         # every loop: delay margin >= this x its declared latency
  disk_margin: 0.4                 # every loop, balanced disk margin alpha
  # Hand-guiding loop PM. The operator's arm against the paper's admittance is a mass-spring-
  # damper, M_d s^2 + (B_d + B_h) s + K_h: at K_h = 2000 N/m, M_d = 25 kg, B_d = 125 N*s/m its
  # damping ratio is 0.32 and even the ideal continuous loop has PM ~35 deg, so 45 deg would
  # reject the paper's Table 2 impedance. 25 deg (damping ratio ~0.22) still catches losses of
  # more than ~10 deg from the force filter, the delays and the servo; GM, disk and delay
  # margins above apply unchanged.
  hand_phase_margin_deg: 25.0
  hand_stiffness: [0.0, 2000.0]    # N/m range of the operator's arm
  hand_damping: 20.0               # N*s/m
