/* ScaraPlant: value references, model data and capabilities (Reference-FMUs style).
 *
 * Every Float64 value lives in ModelData.r[] at the index of its value reference, so
 * fmi3Get/SetFloat64 are array copies. The order must match modelDescription.xml
 * (tests/test_plant_fmu.py checks names, value references and start values).
 */
#ifndef SCARAPLANT_CONFIG_H
#define SCARAPLANT_CONFIG_H

#include <stdbool.h>
#include <stdint.h>

#define MODEL_IDENTIFIER ScaraPlant
#define INSTANTIATION_TOKEN "{5c1f3a52-8e0b-4f7c-9d2a-6b3e41a0c7d5}"

/* Float64 value references (= indices into ModelData.r) */
typedef enum {
    vr_time = 0,
    /* parameters: links [m, kg, m, kg*m^2] */
    vr_link1_length, vr_link1_mass, vr_link1_com, vr_link1_inertia,
    vr_link2_length, vr_link2_mass, vr_link2_com, vr_link2_inertia,
    /* parameters: joint 1 [rad, rad, rad, kg*m^2, 1, N*m, N*m*s/rad, N*m] */
    vr_joint1_q_min, vr_joint1_q_max, vr_joint1_end_stop_offset, vr_joint1_rotor_inertia,
    vr_joint1_gear_ratio, vr_joint1_torque_max, vr_joint1_viscous, vr_joint1_coulomb,
    /* parameters: joint 2 */
    vr_joint2_q_min, vr_joint2_q_max, vr_joint2_end_stop_offset, vr_joint2_rotor_inertia,
    vr_joint2_gear_ratio, vr_joint2_torque_max, vr_joint2_viscous, vr_joint2_coulomb,
    /* parameters: contact, friction smoothing, sensor, hand, brake, solver, start */
    vr_end_stop_stiffness, vr_end_stop_damping, vr_friction_smoothing_velocity,
    vr_force_sensor_range, vr_force_sensor_noise_std, vr_force_sensor_bias_x, vr_force_sensor_bias_y,
    vr_hand_stiffness, vr_hand_damping,
    vr_brake_stiffness, vr_brake_damping, vr_joint1_brake_torque, vr_joint2_brake_torque,
    vr_solver_step, vr_q1_start, vr_q2_start,
    /* inputs */
    vr_torque_1, vr_torque_2, vr_hand_anchor_x, vr_hand_anchor_y, vr_hand_velocity_x, vr_hand_velocity_y,
    /* outputs (contiguous, in the order of plant_fmu.plant.PlantOutputs) */
    vr_q1, vr_q2, vr_q1_true, vr_q2_true, vr_qd1, vr_qd2,
    vr_force_sensor_x, vr_force_sensor_y, vr_ee_x, vr_ee_y,
    vr_contact_force_x, vr_contact_force_y, vr_torque_applied_1, vr_torque_applied_2,
    N_FLOAT64
} Float64VR;

#define FIRST_PARAMETER vr_link1_length
#define LAST_PARAMETER vr_q2_start
#define FIRST_INPUT vr_torque_1
#define LAST_INPUT vr_hand_velocity_y
#define FIRST_OUTPUT vr_q1

/* Boolean value references: BOOL_BASE + index into ModelData.b */
#define BOOL_BASE 100
typedef enum {
    vb_enable = 0, vb_brake, vb_hand_engaged,       /* inputs */
    vb_end_stop_1, vb_end_stop_2, vb_brake_engaged, /* outputs */
    N_BOOLEAN
} BooleanIdx;
#define FIRST_BOOL_OUTPUT vb_end_stop_1

/* Int32 parameters: encoder counts per motor revolution */
#define INT32_BASE 200
#define N_INT32 2

/* UInt64 parameter: noise seed */
#define VR_SEED 300

/* Int64 local: number of internal RK4 steps taken since initialization */
#define VR_SOLVER_STEPS 400

/* ModelData is plain old data: the FMU state is a byte copy of it. */
typedef struct {
    double r[N_FLOAT64];
    bool b[N_BOOLEAN];
    int32_t encoder_counts[N_INT32];
    uint64_t seed;
    int64_t solver_steps;
    /* continuous state: q1, q2 [rad], qd1, qd2 [rad/s] */
    double x[4];
    /* brake anchor angles [rad]: the brake spring pulls toward these */
    double q_lock[2];
    bool brake_was_on;
    /* xoshiro256** state of the sensor-noise generator */
    uint64_t rng[4];
    /* cached in exitInitializationMode from the parameters */
    double a1, a2, a3, jr1, jr2;
    double stop_lo[2], stop_hi[2];
    double quantum[2];
    double viscous[2], coulomb[2], brake_torque[2], inv_vs;
} ModelData;

#endif
