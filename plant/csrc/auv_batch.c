/* The batch path: N independent AUV models stepped by one call per control step, for the
 * training environment. The same model code as the FMU (auv_model.c), addressed through the
 * same variable table, so both give the same trajectory for the same commands. */
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "auv_access.h"
#include "auv_guid.h"
#include "auv_model.h"

typedef struct {
    int n;
    auv_model *m;
    int *initialized;
    int n_outputs;
    unsigned *output_vr;
    int *output_is_bool;
    char error[AUV_ERROR_LEN + 32];
} auv_batch;

AUV_EXPORT const char *auv_guid(void) { return AUV_GUID; }

AUV_EXPORT void auv_batch_free(auv_batch *b) {
    if (!b) return;
    for (int i = 0; i < b->n; i++) auv_free(&b->m[i]);
    free(b->m); free(b->initialized); free(b->output_vr); free(b->output_is_bool); free(b);
}

AUV_EXPORT auv_batch *auv_batch_new(int n) {
    if (n < 1) return NULL;
    auv_batch *b = calloc(1, sizeof *b);
    if (!b) return NULL;
    b->n = n;
    b->m = calloc((size_t)n, sizeof *b->m);
    b->initialized = calloc((size_t)n, sizeof(int));
    b->output_vr = calloc((size_t)auv_variable_count(), sizeof(unsigned));
    b->output_is_bool = calloc((size_t)auv_variable_count(), sizeof(int));
    if (!b->m || !b->initialized || !b->output_vr || !b->output_is_bool) { auv_batch_free(b); return NULL; }
    for (int i = 0; i < n; i++) auv_set_defaults(&b->m[i]);
    for (int i = 0; i < auv_variable_count(); i++) {
        const auv_variable *v = auv_variable_at(i);
        if (strcmp(v->causality, "output") != 0) continue;
        b->output_vr[b->n_outputs] = v->vr;
        b->output_is_bool[b->n_outputs] = v->type == AUV_BOOLEAN;
        b->n_outputs++;
    }
    return b;
}

AUV_EXPORT int auv_batch_size(const auv_batch *b) { return b->n; }
AUV_EXPORT int auv_batch_output_count(const auv_batch *b) { return b->n_outputs; }
AUV_EXPORT unsigned auv_batch_output_vr(const auv_batch *b, int k) { return b->output_vr[k]; }
AUV_EXPORT const char *auv_batch_error(const auv_batch *b) { return b->error; }

static int bad_index(auv_batch *b, int i) {
    if (i < 0 || i >= b->n) { snprintf(b->error, sizeof b->error, "vehicle index %d out of range [0, %d)", i, b->n); return 1; }
    return 0;
}
static int fail(auv_batch *b, int i) {
    snprintf(b->error, sizeof b->error, "vehicle %d: %s", i, b->m[i].error);
    return -1;
}

/* Parameters: set on a vehicle before its next (re)initialisation. */
AUV_EXPORT int auv_batch_set_real(auv_batch *b, int i, unsigned vr, double value) {
    if (bad_index(b, i)) return -1;
    return auv_set_real(&b->m[i], vr, value, 0) ? fail(b, i) : 0;
}
AUV_EXPORT int auv_batch_set_integer(auv_batch *b, int i, unsigned vr, int value) {
    if (bad_index(b, i)) return -1;
    return auv_set_integer(&b->m[i], vr, value, 0) ? fail(b, i) : 0;
}
AUV_EXPORT int auv_batch_set_boolean(auv_batch *b, int i, unsigned vr, int value) {
    if (bad_index(b, i)) return -1;
    return auv_set_boolean(&b->m[i], vr, value, 0) ? fail(b, i) : 0;
}
AUV_EXPORT int auv_batch_set_string(auv_batch *b, int i, unsigned vr, const char *value) {
    if (bad_index(b, i)) return -1;
    return auv_set_string(&b->m[i], vr, value, 0) ? fail(b, i) : 0;
}

/* (Re)initialise vehicle i from its parameters: the start of an episode. The obstacle string
 * is parsed again only if it changed. */
AUV_EXPORT int auv_batch_init(auv_batch *b, int i) {
    if (bad_index(b, i)) return -1;
    if (auv_init(&b->m[i])) return fail(b, i);
    b->initialized[i] = 1;
    return 0;
}

/* Start new episodes for k vehicles in one call: pose[j] = (north, east, psi), seed[j]. */
AUV_EXPORT int auv_batch_reset(auv_batch *b, int k, const int *idx, const double *pose, const int *seed) {
    for (int j = 0; j < k; j++) {
        int i = idx[j];
        if (bad_index(b, i)) return -1;
        auv_model *m = &b->m[i];
        m->p.initial_north = pose[3 * j]; m->p.initial_east = pose[3 * j + 1]; m->p.initial_psi = pose[3 * j + 2];
        m->p.seed = seed[j];
        if (auv_batch_init(b, i)) return -1;
    }
    return 0;
}

/* inputs: n x 7 (surge_cmd, yaw_cmd, current_north, current_east, target_north, target_east,
 * target_radius); outputs: n x auv_batch_output_count() in the table's order of outputs. */
AUV_EXPORT int auv_batch_step(auv_batch *b, const double *inputs, long long substeps, double *outputs) {
    static const char *names[7] = {"surge_cmd", "yaw_cmd", "current_north", "current_east", "target_north", "target_east", "target_radius"};
    for (int i = 0; i < b->n; i++) {
        if (!b->initialized[i]) { snprintf(b->error, sizeof b->error, "vehicle %d is not initialised", i); return -1; }
        const double *x = inputs + 7 * (size_t)i;
        for (int k = 0; k < 7; k++) if (auv_check_input(&b->m[i], names[k], x[k])) return fail(b, i);
    }
    for (int i = 0; i < b->n; i++) {
        auv_model *m = &b->m[i];
        const double *x = inputs + 7 * (size_t)i;
        m->in.surge_cmd = x[0]; m->in.yaw_cmd = x[1]; m->in.current_north = x[2]; m->in.current_east = x[3];
        m->in.target_north = x[4]; m->in.target_east = x[5]; m->in.target_radius = x[6];
        if (substeps > 0) auv_step(m, substeps);
        else auv_update_outputs(m);
    }
    if (outputs) {
        for (int i = 0; i < b->n; i++) {
            double *row = outputs + (size_t)b->n_outputs * i;
            for (int k = 0; k < b->n_outputs; k++) {
                if (b->output_is_bool[k]) { int v = 0; auv_get_boolean(&b->m[i], b->output_vr[k], &v); row[k] = v; }
                else auv_get_real(&b->m[i], b->output_vr[k], &row[k]);
            }
        }
    }
    return 0;
}

/* Geometry probes for tests and for planners that need the same sensor model. */
AUV_EXPORT double auv_batch_sonar_range(const auv_batch *b, int i, int sonar, double north, double east, double psi) {
    return auv_sonar_range(&b->m[i], sonar, north, east, psi);
}
AUV_EXPORT double auv_batch_segment_clearance(const auv_batch *b, int i, double an, double ae, double bn, double be) {
    return auv_segment_clearance(&b->m[i], an, ae, bn, be);
}
