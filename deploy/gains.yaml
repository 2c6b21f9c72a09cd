# Controller gains and supervisor rule bases for the FUM SCARA.
#   [paper]      taken from the paper;   [assumption] our choice, with the reason beside it.
# Units: SI (kg, N*s/m, N*m/rad, s); joint membership breakpoints are in degrees.

impedance:
  mass: [25.0, 25.0]               # [paper] Table 2, kg (x, y)
  damping: [125.0, 125.0]          # [paper] Table 2, N*s/m (x, y); stiffness 0
  supervisor_enabled: true         # false = conventional impedance control (the baseline)
  dls_epsilon: 0.02                # [assumption] m/rad: J^-1 is damped below this sigma_min
  joint_damping_cartesian_max: 2000.0  # [assumption] N*s/m bound on J^-T B_j J^-1
  reduced_speed: 0.25              # m/s at the tool: the reduced hand-guiding speed of ISO 10218-1 (250 mm/s)
  # [assumption] the admittance's speed cap: below reduced_speed by what the reference's take-over
  # blend and the servo's tracking add when the admittance runs into it (after a hold, catching
  # up with the hand: up to ~10 %; check-stability's hold and resume runs measure the tool against 0.25)
  max_speed: 0.22                  # m/s
  force_deadband: 0.5              # [assumption] N, ~4x the filtered noise (0.14 N rms): no drift at rest
  # Staleness: three chain periods at 100 Hz, as the position controller's hold_after, so one
  # missing or late message (a sample two periods old) never trips it.
  force_timeout: 0.030             # s: an older force sample counts as zero force
  damping_timeout: 0.030           # s: an older damping command -> fallback_damping
  fallback_damping: {b_c: 2000.0, b_j: [250.0, 250.0]}  # the supervisors' maxima, the predictive rules
                                   # counted (checked): a silent supervisor makes the arm as heavy as it
                                   # could ever ask for
  safety:
    # The hard layer and the safety monitor (beyond the paper). The arm never passes a joint
    # range end nor goes below kappa_min: the setpoint bounds sit inside them by a margin that
    # `leadthrough check-limits` derives from the robot file and the position gains (how far the
    # servo gives way under the largest push it holds, and how far a safety stop travels).
    enabled: true                  # off only in the simulated baseline (a board plant keeps it)
    kappa_min: 0.025               # [assumption] |q2| >= 7 deg; below the FLC's lower band
    kappa_margin_deg: 0.0          # extra margin [deg] on top of the derived one
    joint_margin_deg: 0.0          # extra margin [deg] on top of the derived one
    brake_decel: 10.0              # [assumption] rad/s^2, braking the setpoint towards a bound: at 20
                                   # it took 27 of joint 1's 60 N*m, at 10 the servo keeps 36 N*m for the push
    hold_deflection_deg: 0.25      # [assumption] the safety stop's hold gives full motor torque at 0.25 deg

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
  # Predictive supervisor (beyond the paper; leadthrough study, issue 16): rule bases on the time
  # to the boundary at the current approach rate, tau [s] (services/supervisor/core.py): the
  # singularity's lower band kappa 0.04 for B_c, each joint's zone end for B_j. Each damping is
  # the larger of the paper's rule and this one. Why these numbers [assumption]: the paper's
  # 250 N*s/m slow a 0.25 m/s approach to 0.08 m/s only, which crosses the 22 mm zone before a
  # 0.35 s reaction; 2000 N*s/m hold an 80 N push to 38 mm/s. Full damping below tau 0.15 s,
  # none above 0.5 s: the arm's approach speed is held near (distance left) / (0.15..0.5 s),
  # so it slows as it nears the boundary and the operator feels the arm lag at once. Moving
  # along a boundary or away from it (tau = tau_max) it adds nothing: no free-space cost.
  predictive:
    enabled: false                 # true: the distributed system runs it too (check-stability passes)
    rate_filter: 0.02              # s, first-order filter on dkappa/dt and d|theta|/dt
    tau_max: 10.0                  # s, the time to the boundary when not approaching it
    max_gap: 0.05                  # s, longest step over which a rate is estimated
    singularity:
      gain: 2000.0                 # N*s/m
      sets:
        soon:  {shape: ramp_down, points: [0.15, 0.5]}
        later: {shape: ramp_up,   points: [0.15, 0.5]}
      rules:
        - {if: soon,  then: 1.0}
        - {if: later, then: 0.0}
    joints:
      - gain: 250.0                # N*m*s/rad: ~1300 N*s/m at the tool for joint 1 (r ~ 0.44 m)
        sets:
          soon:  {shape: ramp_down, points: [0.15, 0.5]}
          later: {shape: ramp_up,   points: [0.15, 0.5]}
        rules:
          - {if: soon,  then: 1.0}
          - {if: later, then: 0.0}
      - gain: 250.0                # N*m*s/rad: capped at joint_damping_cartesian_max at the tool
        sets:
          soon:  {shape: ramp_down, points: [0.15, 0.5]}
          later: {shape: ramp_up,   points: [0.15, 0.5]}
        rules:
          - {if: soon,  then: 1.0}
          - {if: later, then: 0.0}

position:
  # [assumption] PID per joint, verified by check-stability against deploy/requirements.yaml.
  # kp, kd: scaled from a 1 kHz reference design (crossover ~100 rad/s) to each joint's inertia
  # (rotor reflected + M_ii) and made derivative-dominated (issue 6: kp 6000/900 -> 3600/540,
  # kd 120/18 -> 108/16.2), so the servo loops keep PM >= 50 deg with the 1.6 ms servo delay
  # (1 computation sample + 0.6 ms transport) at every elbow angle, hand on or off.
  # ki (issue 14): 30000/4500 put the integrator zeros at ki/kp = 8.3 rad/s, right at the hand
  # loop's crossover (6-8 rad/s), where the joint-2 servo is only a few times stiffer than a
  # tensed arm; their phase lag cost the hand loop ~7 deg (PM 16 deg against a 3000 N/m arm).
  # ki/kp = 2.8 rad/s (10000/1500) moves them a factor 2.5 below it; the integral still removes
  # the Coulomb friction (2 / 1 N*m: 0.6 / 1.9 mrad static error) within ~0.4 s.
  # ff_velocity: the joint's viscous friction [N*m*s/rad], so the PID does not have to supply it.
  # tau_d: derivative filter 0.8 ms (corner 1250 rad/s, ~10x the servo crossover).
  # ff_acceleration 0: the reference's velocity changes in small steps at each chain-rate take-over
  # (the blend's offset rate); differentiating them would kick the torque every chain period.
  joints:
    - {kp: 3600.0, ki: 10000.0, kd: 108.0, tau_d: 0.0008, ff_velocity: 1.0, ff_acceleration: 0.0}
    - {kp: 540.0,  ki: 1500.0,  kd: 16.2,  tau_d: 0.0008, ff_velocity: 0.5, ff_acceleration: 0.0}
  velocity_filter_tau: 0.002       # s
  # The hand chain's setpoints are the servo side's heartbeat. The link watchdog has two tiers
  # (services/position/core.py GuidingLatch and LinkTiers; docs/architecture.md "Fail safe"):
  # - late (hold): no new setpoint came for hold_after, or the newest is more than
  #   setpoint_timeout past its own time. The controller holds the measured pose (stiffer, never
  #   easier to move), its command and so the plant's state say so, the impedance re-anchors on
  #   the measured pose, and guiding resumes by itself on the first fresh setpoint computed
  #   during the hold that lies within resume_tolerance of the pose: no jump. hold_after is three
  #   chain periods at 100 Hz (two setpoints missing): one late setpoint only extrapolates the
  #   reference. setpoint_timeout bounds that extrapolation (0.5 a t^2 <= 1.3 mm at the hand's
  #   ~1 m/s^2) and lets a steadily slow chain (two hosts, a board) guide.
  # - lost (brake): no new setpoint for brake_after, a hold not resumed within brake_after, more
  #   than holds_max holds within holds_window, or a setpoint answering a measurement older than
  #   link_max_lag. Brake on; guiding again only after the enabling switch is released and
  #   pressed again. A cut link is held within hold_after and braked within brake_after (plus
  #   the cycle that applies each) of the last setpoint that came through; the operator feels a
  #   catch, and the arm is stiff all the while. More than three catches in two seconds is a
  #   link nobody can guide by: a clear stop instead of a stutter.
  setpoint_timeout: 0.050          # s past the setpoint's own time
  hold_after: 0.030                # s since the newest setpoint came
  brake_after: 0.100               # s
  holds_max: 3
  holds_window: 2.0                # s
  link_max_lag: 0.1                # s
  resume_tolerance: 0.001          # rad: guiding resumes only from the measured pose (<= 0.9 mm at the tool)

sensor:
  # [assumption] corner of each of two first-order stages, run at the chain rate (100 Hz) and
  # discretised exactly (pole exp(-2 pi f_c T)), so any corner is stable; a lower one filters
  # more and delays more. Hand motion is < 5 Hz; the hand loop's phase margin sets the floor
  # (check-stability at 100 Hz: 40 Hz 26.1 deg, 35 Hz 25.6, 30 Hz 25.0, 25 Hz 24.0 < the 25
  # required). 40 Hz keeps the margin the loop had at 200 Hz with 50 Hz (25.9 deg); the
  # filtered noise is 0.17 N rms for the 0.2 N sensor (a sample every 10 ms), the 0.5 N force
  # deadband ~3 of it.
  cutoff_hz: 40.0
  tare_time: 0.2                   # s averaged at start-up as the bias (a time: the same at any chain rate)

