/* The AUV of the paper (section 2.1, Eq. 1-9) and its world: one C core shared by the
 * FMI 2.0 co-simulation FMU (fmi2_glue.c) and the batch path for training (auv_batch.c).
 *
 * Notation follows the paper and Fossen: eta = [north, east, psi] (Eq. 1), nu = [u, v, r],
 * M = M_A + M_RB (Eq. 4-5), C(nu) = C_A(nu) + C_RB(nu) (Eq. 6-7), D(nu) = D + D_n(nu)
 * (Eq. 8-9), tau = [tau_u, 0, tau_r]. The state integrated is the velocity relative to the
 * water, nu_r = nu - nu_c (Fossen 2011, Property 8.1: valid for an irrotational current that
 * is constant over a step), so the ground velocity is the paper's Eq. (15).
 *
 * Everything lives in one auv_model value: many instances are independent.
 */
#ifndef MAPLESS_AUV_MODEL_H
#define MAPLESS_AUV_MODEL_H

#include <stdint.h>

#define AUV_N_SONARS 10
#define AUV_ERROR_LEN 512

enum { AUV_OBS_CIRCLE = 0, AUV_OBS_POLYGON = 1 };

typedef struct {
    int kind;
    double cn, ce;       /* circle centre, or polygon vertex centroid (broad phase) */
    double radius;       /* circle radius, or bounding radius around (cn, ce) */
    int first_vertex;    /* polygons: index into the world's vertex arrays */
    int n_vertices;
} auv_obstacle;

typedef struct {
    int n_obstacles;
    auv_obstacle *obstacles;
    int n_vertices;
    double *vn, *ve;     /* polygon vertices, north and east */
    double *scratch;     /* one double per obstacle, for the broad phase */
} auv_world;

/* Parameters: set before initialisation (FMI "fixed" parameters). */
typedef struct {
    /* rigid body, Eq. (5) */
    double mass, Iz;
    /* added mass, Eq. (4) */
    double X_udot, Y_vdot, Y_rdot, N_rdot;
    /* linear damping, Eq. (8) */
    double X_u, Y_v, Y_r, N_v, N_r;
    /* quadratic damping, Eq. (9) */
    double X_uu, Y_vv, Y_rv, Y_vr, Y_rr, N_vv, N_rv, N_vr, N_rr;
    /* propulsion: two stern propellers at +-prop_offset from the centreline */
    double thrust_max, prop_offset;
    /* hull capsule and safety shell */
    double length, hull_radius, shell_radius;
    /* sonars */
    double sonar_range_max, sonar_x, sonar_period, sonar_noise_std, sonar_dropout;
    double sonar_bearing_deg[AUV_N_SONARS], sonar_width_deg[AUV_N_SONARS];
    /* inertial navigation measurement noise (one standard deviation) */
    double ins_period, ins_pos_std, ins_psi_std, ins_vel_std, ins_r_std;
    /* integration; the longest communication step the FMU takes in one call */
    double internal_step, max_communication_step;
    /* initial state */
    double initial_north, initial_east, initial_psi, initial_u;
    /* world */
    double world_north, world_east;
    int walls;
    int seed;
} auv_params;

/* Inputs: may change between communication steps. */
typedef struct {
    double surge_cmd, yaw_cmd;          /* normalised, [-0.2, 1] and [-1, 1] */
    double current_north, current_east; /* m/s, earth frame */
    double target_north, target_east, target_radius;
} auv_inputs;

/* The dynamic state: everything a save/restore must carry, and nothing else. */
typedef struct {
    int64_t steps;                      /* internal steps taken since initialisation */
    double eta[3];                      /* north, east, psi */
    double nu_r[3];                     /* u_r, v_r, r relative to the water */
    double thrust_port, thrust_starboard;
    double sonar[AUV_N_SONARS];
    double ins[6];                      /* north, east, psi, u, v, r as measured */
    int collided, target_reached;
    double clearance, min_clearance;
    double clearance_bound, moved_since_bound; /* lower bound on the hull's distance, and motion since */
    double last_target[3];              /* target the reached latch refers to */
    uint64_t rng[4];
    int has_spare_normal;
    double spare_normal;
} auv_state;

/* Outputs in the form the variable table reads them. */
typedef struct {
    double north, east, psi, u, v, r;
    double ins_north, ins_east, ins_psi, ins_u, ins_v, ins_r;
    double sonar_range[AUV_N_SONARS];
    int collided, target_reached;
    double thrust_port, thrust_starboard;
    double clearance, min_clearance;
    double time;
} auv_outputs;

typedef struct {
    auv_params p;
    auv_inputs in;
    auv_state s;
    auv_outputs out;
    char *obstacles;                    /* the obstacle string parameter (owned) */
    auv_world world;
    int world_dirty;                    /* obstacles changed since the world was parsed */
    int substeps_per_sonar, substeps_per_ins;
    char error[AUV_ERROR_LEN];          /* last error, for the FMI logger or Python */
} auv_model;

/* Lifecycle. auv_init parses the world, checks parameters and sets the initial state;
 * it returns 0 on success, or -1 with the reason in m->error. */
void auv_set_defaults(auv_model *m);
int auv_init(auv_model *m);
void auv_free(auv_model *m);
int auv_set_obstacles(auv_model *m, const char *text);

/* Advance n internal steps of p.internal_step with the current inputs. */
void auv_step(auv_model *m, int64_t n);
void auv_update_outputs(auv_model *m);

/* Validate an input value; returns 0, or -1 with the reason in m->error. */
int auv_check_input(auv_model *m, const char *name, double value);

/* Geometry, exposed for tests: distance from the segment (a, b) to the world's obstacles and
 * walls (0 when they touch), and one sonar reading for a given pose. */
double auv_segment_clearance(const auv_model *m, double an, double ae, double bn, double be);
double auv_sonar_range(const auv_model *m, int i, double north, double east, double psi);

/* Parse an obstacle string into a world; returns 0 or -1 with the reason in err. */
int auv_world_parse(auv_world *w, const char *text, char *err, int err_len);
void auv_world_free(auv_world *w);

#endif
