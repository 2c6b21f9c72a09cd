/* ScaraPlant physics: horizontal 2-link SCARA with motors, friction, end stops, a brake,
 * the operator's hand as a spring-damper, an encoder and a 2-axis force sensor.
 *
 *   M(q) qdd + C(q, qd) qd = tau_m - tau_f + tau_stop + tau_brake + J^T F_hand
 *
 * M includes the rotor inertia J_m N^2 on the diagonal. All values are SI (m, kg, rad, s, N).
 */
#include <math.h>
#include <stdio.h>
#include <string.h>

#include "model.h"

#define PI 3.14159265358979323846
#define DEG (PI / 180.0)

typedef struct {
    const char *name;
    VarKind kind;
    double min;     /* lower bound; -INFINITY for none */
    bool exclusive; /* min itself refused */
    double start;
} VarInfo;

#define P(n, m, x, s) {n, KIND_PARAMETER, m, x, s}
#define FREE(n, k, s) {n, k, -INFINITY, false, s}

/* Indexed by Float64VR; names and start values must match modelDescription.xml. */
static const VarInfo VARS[N_FLOAT64] = {
    FREE("time", KIND_INDEPENDENT, 0.0),
    P("link1_length", 0.0, true, 0.325), P("link1_mass", 0.0, true, 6.0),
    P("link1_com", 0.0, false, 0.16), P("link1_inertia", 0.0, false, 0.060),
    P("link2_length", 0.0, true, 0.275), P("link2_mass", 0.0, true, 3.5),
    P("link2_com", 0.0, false, 0.14), P("link2_inertia", 0.0, false, 0.025),
    FREE("joint1_q_min", KIND_PARAMETER, -110.0 * DEG), FREE("joint1_q_max", KIND_PARAMETER, 110.0 * DEG),
    P("joint1_end_stop_offset", 0.0, false, 0.5 * DEG), P("joint1_rotor_inertia", 0.0, false, 3.3e-5),
    P("joint1_gear_ratio", 0.0, true, 100.0), P("joint1_torque_max", 0.0, true, 60.0),
    P("joint1_viscous", 0.0, false, 1.0), P("joint1_coulomb", 0.0, false, 2.0),
    FREE("joint2_q_min", KIND_PARAMETER, -130.0 * DEG), FREE("joint2_q_max", KIND_PARAMETER, 130.0 * DEG),
    P("joint2_end_stop_offset", 0.0, false, 0.5 * DEG), P("joint2_rotor_inertia", 0.0, false, 1.4e-5),
    P("joint2_gear_ratio", 0.0, true, 80.0), P("joint2_torque_max", 0.0, true, 30.0),
    P("joint2_viscous", 0.0, false, 0.5), P("joint2_coulomb", 0.0, false, 1.0),
    P("end_stop_stiffness", 0.0, true, 20000.0), P("end_stop_damping", 0.0, false, 200.0),
    P("friction_smoothing_velocity", 0.0, true, 0.01),
    P("force_sensor_range", 0.0, true, 200.0), P("force_sensor_noise_std", 0.0, false, 0.2),
    FREE("force_sensor_bias_x", KIND_PARAMETER, 0.5), FREE("force_sensor_bias_y", KIND_PARAMETER, -0.3),
    P("hand_stiffness", 0.0, false, 1000.0), P("hand_damping", 0.0, false, 20.0),
    P("brake_stiffness", 0.0, true, 1.0e5), P("brake_damping", 0.0, false, 200.0),
    P("joint1_brake_torque", 0.0, false, 100.0), P("joint2_brake_torque", 0.0, false, 50.0),
    P("solver_step", 0.0, true, 1.0e-4),
    FREE("q1_start", KIND_PARAMETER, 0.0), FREE("q2_start", KIND_PARAMETER, 0.0),
    FREE("torque_1", KIND_INPUT, 0.0), FREE("torque_2", KIND_INPUT, 0.0),
    FREE("hand_anchor_x", KIND_INPUT, 0.6), FREE("hand_anchor_y", KIND_INPUT, 0.0),
    FREE("hand_velocity_x", KIND_INPUT, 0.0), FREE("hand_velocity_y", KIND_INPUT, 0.0),
    FREE("q1", KIND_OUTPUT, 0.0), FREE("q2", KIND_OUTPUT, 0.0),
    FREE("q1_true", KIND_OUTPUT, 0.0), FREE("q2_true", KIND_OUTPUT, 0.0),
    FREE("qd1", KIND_OUTPUT, 0.0), FREE("qd2", KIND_OUTPUT, 0.0),
    FREE("force_sensor_x", KIND_OUTPUT, 0.0), FREE("force_sensor_y", KIND_OUTPUT, 0.0),
    FREE("ee_x", KIND_OUTPUT, 0.0), FREE("ee_y", KIND_OUTPUT, 0.0),
    FREE("contact_force_x", KIND_OUTPUT, 0.0), FREE("contact_force_y", KIND_OUTPUT, 0.0),
    FREE("torque_applied_1", KIND_OUTPUT, 0.0), FREE("torque_applied_2", KIND_OUTPUT, 0.0),
};

const char *model_float64_name(unsigned vr) { return VARS[vr].name; }
VarKind model_float64_kind(unsigned vr) { return VARS[vr].kind; }

void model_set_defaults(ModelData *d) {
    memset(d, 0, sizeof(*d));
    for (int i = 0; i < N_FLOAT64; i++) d->r[i] = VARS[i].start;
    d->encoder_counts[0] = 10000;
    d->encoder_counts[1] = 10000;
    d->seed = 0;
}

const char *model_check_float64(unsigned vr, double v) {
    if (!isfinite(v)) return "must be finite";
    const VarInfo *info = &VARS[vr];
    if (info->exclusive ? v <= info->min : v < info->min) return info->exclusive ? "must be > 0" : "must be >= 0";
    return NULL;
}

const char *model_check_int32(unsigned idx, int32_t v) {
    (void)idx;
    return v >= 1 ? NULL : "must be >= 1";
}

bool model_validate(const ModelData *d, char *msg, size_t n) {
    for (unsigned vr = FIRST_PARAMETER; vr <= LAST_INPUT; vr++) {
        const char *why = model_check_float64(vr, d->r[vr]);
        if (why) {
            snprintf(msg, n, "%s = %g is refused: %s", VARS[vr].name, d->r[vr], why);
            return false;
        }
    }
    for (unsigned j = 0; j < 2; j++) {
        const double lo = d->r[j ? vr_joint2_q_min : vr_joint1_q_min];
        const double hi = d->r[j ? vr_joint2_q_max : vr_joint1_q_max];
        const double off = d->r[j ? vr_joint2_end_stop_offset : vr_joint1_end_stop_offset];
        const double q0 = d->r[j ? vr_q2_start : vr_q1_start];
        if (!(lo < hi)) {
            snprintf(msg, n, "joint%u_q_min = %g must be below joint%u_q_max = %g", j + 1, lo, j + 1, hi);
            return false;
        }
        if (q0 < lo - off || q0 > hi + off) {
            snprintf(msg, n, "q%u_start = %g lies outside the end stops [%g, %g]", j + 1, q0, lo - off, hi + off);
            return false;
        }
        if (d->encoder_counts[j] < 1) {
            snprintf(msg, n, "joint%u_encoder_counts = %d is refused: must be >= 1", j + 1, d->encoder_counts[j]);
            return false;
        }
    }
    return true;
}

/* ------------------------------------------------------------------ noise generator */

static uint64_t splitmix64(uint64_t *s) {
    uint64_t z = (*s += 0x9E3779B97F4A7C15ULL);
    z = (z ^ (z >> 30)) * 0xBF58476D1CE4E5B9ULL;
    z = (z ^ (z >> 27)) * 0x94D049BB133111EBULL;
    return z ^ (z >> 31);
}

static uint64_t rotl(uint64_t x, int k) { return (x << k) | (x >> (64 - k)); }

static uint64_t xoshiro256ss(uint64_t s[4]) {
    const uint64_t result = rotl(s[1] * 5, 7) * 9;
    const uint64_t t = s[1] << 17;
    s[2] ^= s[0];
    s[3] ^= s[1];
    s[1] ^= s[2];
    s[0] ^= s[3];
    s[2] ^= t;
    s[3] = rotl(s[3], 45);
    return result;
}

/* Two independent standard normal samples (Box-Muller). */
static void gauss2(uint64_t s[4], double *z0, double *z1) {
    const double u1 = ((double)(xoshiro256ss(s) >> 11) + 1.0) * 0x1.0p-53; /* (0, 1] */
    const double u2 = (double)(xoshiro256ss(s) >> 11) * 0x1.0p-53;         /* [0, 1) */
    const double rad = sqrt(-2.0 * log(u1));
    *z0 = rad * cos(2.0 * PI * u2);
    *z1 = rad * sin(2.0 * PI * u2);
}

/* ------------------------------------------------------------------ dynamics */

/* tanh from one exp (glibc's exp is several times cheaper than its tanh);
 * absolute error below 3e-16, which is what the friction torque needs */
static double smooth_sign(double x) {
    if (x > 20.0) return 1.0;
    if (x < -20.0) return -1.0;
    return 1.0 - 2.0 / (exp(2.0 * x) + 1.0);
}

/* Inputs held over one communication step. */
typedef struct {
    double tau_m[2];       /* motor torque after enable and saturation [N*m] */
    bool brake, hand;
    double ph[2], vh[2];   /* hand anchor at the step start [m] and its velocity [m/s] */
} Held;

/* Hand force [N] in the base frame at state x, elapsed time s [s] into the step, given the
 * sines and cosines of q1 and q1 + q2. */
static void hand_force(const ModelData *d, const Held *u, const double x[4], double s, double s1, double c1,
                       double s12, double c12, double F[2]) {
    const double l1 = d->r[vr_link1_length], l2 = d->r[vr_link2_length];
    const double px = l1 * c1 + l2 * c12, py = l1 * s1 + l2 * s12;
    /* tool-point velocity J qd */
    const double vx = -(l1 * s1 + l2 * s12) * x[2] - l2 * s12 * x[3];
    const double vy = (l1 * c1 + l2 * c12) * x[2] + l2 * c12 * x[3];
    const double K = d->r[vr_hand_stiffness], B = d->r[vr_hand_damping];
    F[0] = K * (u->ph[0] + u->vh[0] * s - px) + B * (u->vh[0] - vx);
    F[1] = K * (u->ph[1] + u->vh[1] * s - py) + B * (u->vh[1] - vy);
}

static double clamp(double x, double lo, double hi) { return x < lo ? lo : (x > hi ? hi : x); }

static void derivatives(const ModelData *d, const Held *u, const double x[4], double s, double dx[4]) {
    const double q[2] = {x[0], x[1]}, qd[2] = {x[2], x[3]};
    const double c2 = cos(q[1]), s2 = sin(q[1]);
    const double m11 = d->a1 + 2.0 * d->a2 * c2 + d->jr1;
    const double m12 = d->a3 + d->a2 * c2;
    const double m22 = d->a3 + d->jr2;
    const double h = d->a2 * s2;
    double tau[2] = {
        u->tau_m[0] + h * (2.0 * qd[0] * qd[1] + qd[1] * qd[1]), /* - C(q, qd) qd */
        u->tau_m[1] - h * qd[0] * qd[0],
    };
    const double K = d->r[vr_end_stop_stiffness], B = d->r[vr_end_stop_damping];
    for (int j = 0; j < 2; j++) {
        tau[j] -= d->viscous[j] * qd[j];
        if (d->coulomb[j] != 0.0) tau[j] -= d->coulomb[j] * smooth_sign(qd[j] * d->inv_vs);
        /* end stops push only while penetrating, never pull */
        if (q[j] > d->stop_hi[j]) {
            const double f = K * (q[j] - d->stop_hi[j]) + B * qd[j];
            if (f > 0.0) tau[j] -= f;
        } else if (q[j] < d->stop_lo[j]) {
            const double f = K * (d->stop_lo[j] - q[j]) - B * qd[j];
            if (f > 0.0) tau[j] += f;
        }
        if (u->brake) {
            const double tb = -d->r[vr_brake_stiffness] * (q[j] - d->q_lock[j]) - d->r[vr_brake_damping] * qd[j];
            tau[j] += clamp(tb, -d->brake_torque[j], d->brake_torque[j]);
        }
    }
    if (u->hand) {
        const double s1 = sin(q[0]), c1 = cos(q[0]);
        const double s12 = s1 * c2 + c1 * s2, c12 = c1 * c2 - s1 * s2; /* angle sum: no more trig */
        double F[2];
        hand_force(d, u, x, s, s1, c1, s12, c12, F);
        const double l1 = d->r[vr_link1_length], l2 = d->r[vr_link2_length];
        tau[0] += (-l1 * s1 - l2 * s12) * F[0] + (l1 * c1 + l2 * c12) * F[1]; /* J^T F */
        tau[1] += -l2 * s12 * F[0] + l2 * c12 * F[1];
    }
    const double inv_det = 1.0 / (m11 * m22 - m12 * m12);
    dx[0] = qd[0];
    dx[1] = qd[1];
    dx[2] = (m22 * tau[0] - m12 * tau[1]) * inv_det;
    dx[3] = (m11 * tau[1] - m12 * tau[0]) * inv_det;
}

static void rk4(const ModelData *d, const Held *u, double x[4], double s, double h) {
    double k1[4], k2[4], k3[4], k4[4], y[4];
    derivatives(d, u, x, s, k1);
    for (int i = 0; i < 4; i++) y[i] = x[i] + 0.5 * h * k1[i];
    derivatives(d, u, y, s + 0.5 * h, k2);
    for (int i = 0; i < 4; i++) y[i] = x[i] + 0.5 * h * k2[i];
    derivatives(d, u, y, s + 0.5 * h, k3);
    for (int i = 0; i < 4; i++) y[i] = x[i] + h * k3[i];
    derivatives(d, u, y, s + h, k4);
    for (int i = 0; i < 4; i++) x[i] += h / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i]);
}

static void hold_inputs(ModelData *d, Held *u) {
    const bool enable = d->b[vb_enable];
    for (int j = 0; j < 2; j++) {
        const double tmax = d->r[j ? vr_joint2_torque_max : vr_joint1_torque_max];
        u->tau_m[j] = enable ? clamp(d->r[vr_torque_1 + j], -tmax, tmax) : 0.0;
    }
    u->brake = d->b[vb_brake];
    u->hand = d->b[vb_hand_engaged];
    u->ph[0] = d->r[vr_hand_anchor_x];
    u->ph[1] = d->r[vr_hand_anchor_y];
    u->vh[0] = d->r[vr_hand_velocity_x];
    u->vh[1] = d->r[vr_hand_velocity_y];
    /* the brake catches the arm where it is when it engages */
    if (u->brake && !d->brake_was_on) {
        d->q_lock[0] = d->x[0];
        d->q_lock[1] = d->x[1];
    }
    d->brake_was_on = u->brake;
}

/* Outputs at the end of a step of length s [s] (the hand anchor extrapolated to s). */
static void compute_outputs(ModelData *d, const Held *u, double s) {
    double *r = d->r;
    const double *x = d->x;
    const double s1 = sin(x[0]), c1 = cos(x[0]), s12 = sin(x[0] + x[1]), c12 = cos(x[0] + x[1]);
    double F[2] = {0.0, 0.0};
    if (u->hand) hand_force(d, u, x, s, s1, c1, s12, c12, F);
    const double l1 = r[vr_link1_length], l2 = r[vr_link2_length];
    for (int j = 0; j < 2; j++) {
        r[vr_q1 + j] = floor(x[j] / d->quantum[j]) * d->quantum[j]; /* encoder count * quantum */
        r[vr_q1_true + j] = x[j];
        r[vr_qd1 + j] = x[2 + j];
        r[vr_torque_applied_1 + j] = u->tau_m[j];
    }
    r[vr_ee_x] = l1 * c1 + l2 * c12;
    r[vr_ee_y] = l1 * s1 + l2 * s12;
    r[vr_contact_force_x] = F[0];
    r[vr_contact_force_y] = F[1];
    /* sensor axes fixed to link 2: rotate the base-frame force by -(q1 + q2) */
    double z0, z1;
    gauss2(d->rng, &z0, &z1);
    const double std = r[vr_force_sensor_noise_std], lim = r[vr_force_sensor_range];
    const double fx = c12 * F[0] + s12 * F[1] + r[vr_force_sensor_bias_x] + std * z0;
    const double fy = -s12 * F[0] + c12 * F[1] + r[vr_force_sensor_bias_y] + std * z1;
    r[vr_force_sensor_x] = clamp(fx, -lim, lim);
    r[vr_force_sensor_y] = clamp(fy, -lim, lim);
    d->b[vb_brake_engaged] = u->brake;
}

void model_initialize(ModelData *d) {
    const double m1 = d->r[vr_link1_mass], c1 = d->r[vr_link1_com], i1 = d->r[vr_link1_inertia];
    const double m2 = d->r[vr_link2_mass], c2 = d->r[vr_link2_com], i2 = d->r[vr_link2_inertia];
    const double l1 = d->r[vr_link1_length];
    d->a1 = i1 + m1 * c1 * c1 + i2 + m2 * (l1 * l1 + c2 * c2);
    d->a2 = m2 * l1 * c2;
    d->a3 = i2 + m2 * c2 * c2;
    const double n1 = d->r[vr_joint1_gear_ratio], n2 = d->r[vr_joint2_gear_ratio];
    d->jr1 = d->r[vr_joint1_rotor_inertia] * n1 * n1;
    d->jr2 = d->r[vr_joint2_rotor_inertia] * n2 * n2;
    d->stop_lo[0] = d->r[vr_joint1_q_min] - d->r[vr_joint1_end_stop_offset];
    d->stop_hi[0] = d->r[vr_joint1_q_max] + d->r[vr_joint1_end_stop_offset];
    d->stop_lo[1] = d->r[vr_joint2_q_min] - d->r[vr_joint2_end_stop_offset];
    d->stop_hi[1] = d->r[vr_joint2_q_max] + d->r[vr_joint2_end_stop_offset];
    for (int j = 0; j < 2; j++) {
        d->viscous[j] = d->r[j ? vr_joint2_viscous : vr_joint1_viscous];
        d->coulomb[j] = d->r[j ? vr_joint2_coulomb : vr_joint1_coulomb];
        d->brake_torque[j] = d->r[j ? vr_joint2_brake_torque : vr_joint1_brake_torque];
    }
    d->inv_vs = 1.0 / d->r[vr_friction_smoothing_velocity];
    d->quantum[0] = 2.0 * PI / ((double)d->encoder_counts[0] * n1);
    d->quantum[1] = 2.0 * PI / ((double)d->encoder_counts[1] * n2);
    d->x[0] = d->r[vr_q1_start];
    d->x[1] = d->r[vr_q2_start];
    d->x[2] = d->x[3] = 0.0;
    d->solver_steps = 0;
    d->brake_was_on = false;
    uint64_t sm = d->seed;
    for (int i = 0; i < 4; i++) d->rng[i] = splitmix64(&sm);
    Held u;
    hold_inputs(d, &u);
    d->b[vb_end_stop_1] = d->x[0] > d->stop_hi[0] || d->x[0] < d->stop_lo[0];
    d->b[vb_end_stop_2] = d->x[1] > d->stop_hi[1] || d->x[1] < d->stop_lo[1];
    compute_outputs(d, &u, 0.0);
}

static void note_stops(ModelData *d, bool *hit) {
    for (int j = 0; j < 2; j++) hit[j] = hit[j] || d->x[j] > d->stop_hi[j] || d->x[j] < d->stop_lo[j];
}

static void brake_slip(ModelData *d, const Held *u) {
    if (!u->brake) return;
    const double kb = d->r[vr_brake_stiffness];
    for (int j = 0; j < 2; j++) {
        const double tmax = d->brake_torque[j];
        const double e = d->x[j] - d->q_lock[j];
        if (kb * fabs(e) > tmax) d->q_lock[j] = d->x[j] - copysign(tmax / kb, e); /* slipping */
    }
}

bool model_do_step(ModelData *d, double dt) {
    Held u;
    hold_inputs(d, &u);
    const double h = d->r[vr_solver_step];
    /* whole solver steps counted with an integer; a remainder (dt not a multiple of h) is one short step */
    const int64_t n = (int64_t)floor(dt / h + 1e-9);
    const double rem = dt - (double)n * h;
    bool hit[2] = {false, false};
    for (int64_t i = 0; i < n; i++) {
        rk4(d, &u, d->x, (double)i * h, h);
        brake_slip(d, &u);
        note_stops(d, hit);
    }
    d->solver_steps += n;
    if (rem > 1e-9 * h) {
        rk4(d, &u, d->x, (double)n * h, rem);
        brake_slip(d, &u);
        note_stops(d, hit);
        d->solver_steps += 1;
    }
    d->b[vb_end_stop_1] = hit[0];
    d->b[vb_end_stop_2] = hit[1];
    compute_outputs(d, &u, dt);
    return isfinite(d->x[0]) && isfinite(d->x[1]) && isfinite(d->x[2]) && isfinite(d->x[3]);
}
