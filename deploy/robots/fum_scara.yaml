# FUM SCARA used as a 2-DOF horizontal planar arm (joints 1 and 2; joints 3-4 fixed).
#
# Provenance of every value:
#   [paper]      Table 1 / section 3.3 of the paper (joint ranges, critical zones).
#   [assumption] not published for the FUM SCARA; taken from a comparable industrial
#                SCARA (HiCNC RSR6600 class: L1 = 325 mm, L2 = 275 mm, 6 kg payload,
#                harmonic drives) or engineering estimates. Change them for your robot.
# Units are SI: m, kg, kg*m^2, rad (written here in degrees where the key says _deg), N*m, s.
name: fum_scara

links:
  - length: 0.325            # [assumption] m, shoulder -> elbow
    mass: 6.0                # [assumption] kg, link 1 incl. elbow motor housing
    com: 0.16                # [assumption] m, centre of mass from joint 1
    inertia: 0.060           # [assumption] kg*m^2 about the COM, z axis
  - length: 0.275            # [assumption] m, elbow -> force-sensor centre (tool point)
    mass: 3.5                # [assumption] kg, link 2 incl. quill, sensor, handle
    com: 0.14                # [assumption] m, centre of mass from joint 2
    inertia: 0.025           # [assumption] kg*m^2 about the COM, z axis

joints:
  - range_deg: [-110.0, 110.0]        # [paper] Table 1
    critical_deg: [-90.0, 90.0]       # [paper] section 3.3: extra damping past +-90 deg
    end_stop_offset_deg: 0.5          # [assumption] hard stop this far past the range
    motor:
      rotor_inertia: 3.3e-5           # [assumption] kg*m^2, motor side (400 W AC servo class)
      gear_ratio: 100.0               # [assumption] harmonic drive
      torque_max: 60.0                # [assumption] N*m, joint side (after the gear)
      brake_torque: 100.0             # [assumption] N*m, joint side: holding brake (motor side x gear)
      encoder_counts_per_rev: 10000   # [assumption] motor side, quadrature-decoded
    friction:
      viscous: 1.0                    # [assumption] N*m*s/rad, joint side
      coulomb: 2.0                    # [assumption] N*m, joint side
  - range_deg: [-130.0, 130.0]        # [paper] Table 1
    critical_deg: [-105.0, 105.0]     # [paper] section 3.3: extra damping past +-105 deg
    end_stop_offset_deg: 0.5          # [assumption]
    motor:
      rotor_inertia: 1.4e-5           # [assumption] kg*m^2 (200 W AC servo class)
      gear_ratio: 80.0                # [assumption] harmonic drive
      torque_max: 30.0                # [assumption] N*m, joint side
      brake_torque: 50.0              # [assumption] N*m, joint side
      encoder_counts_per_rev: 10000   # [assumption]
    friction:
      viscous: 0.5                    # [assumption] N*m*s/rad
      coulomb: 1.0                    # [assumption] N*m

end_stop:
  stiffness: 20000.0          # [assumption] N*m/rad, hard rubber bumper
  damping: 200.0              # [assumption] N*m*s/rad

brake:
  # Holding brakes (stop category 1: the safety monitor brakes, then holds): engaged, a stiff
  # spring about the pose where they caught the arm, slipping past each joint's brake_torque.
  stiffness: 1.0e5            # [assumption] N*m/rad
  damping: 200.0              # [assumption] N*m*s/rad

friction_smoothing_velocity: 0.01   # [assumption] rad/s, Coulomb term uses tanh(qd / this)

force_sensor:
  # 2-axis sensor at the tool point, axes fixed to link 2 (x along the link). [paper] 2 axes.
  range: 200.0                # [assumption] N per axis; beyond it a sample is invalid
  noise_std: 0.2              # [assumption] N, white Gaussian per axis
  bias: [0.5, -0.3]           # [assumption] N, sensor-frame offset removed by taring

hand:
  # The operator's hand as a spring-damper between the hand anchor and the tool point.
  stiffness: 1000.0           # [assumption] N/m, relaxed grip (human arm 200-2000 N/m)
  damping: 20.0               # [assumption] N*s/m

board:
  # The robot's I/O board (plant: board; docs/board-protocol.md): counts <-> SI units.
  # Encoder counts per motor revolution and gear ratios are joints[i].motor's, so one joint
  # revolution is encoder_counts_per_rev * gear_ratio counts; q = sign * (counts - offset) * 2 pi / that.
  encoder_sign: [1, -1]                 # [assumption] joint 2's encoder is mounted reversed
  encoder_offset_counts: [12000, -3500] # [assumption] count reading at q = 0 (from homing)
  dac_scale: [0.002, 0.001]             # [assumption] N*m joint side per DAC count (16-bit DAC,
                                        #   full scale +-65.5 / +-32.8 N*m, above torque_max)
  dac_max_counts: 32767                 # [assumption] signed 16-bit DAC
  force_matrix:                         # [assumption] N per ADC count, F = M (adc - offset);
    - [0.008, 0.0001]                   #   16-bit ADC, +-262 N full scale, 1 % cross-talk
    - [-0.00008, 0.008]
  force_offset_counts: [40, -25]        # [assumption] ADC reading at zero force (electrical zero)
  adc_max_counts: 32767                 # [assumption] signed 16-bit ADC
