/* Access to the model's variables by value reference, generated from the one table in
 * auv_variables.h, and the table itself exported for mapless.plant (which writes the FMU's
 * modelDescription.xml from it). Shared by the FMI glue and the batch path. */
#include "auv_access.h"

#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "auv_variables.h"

/* --- the table, as data ------------------------------------------------------------ */
#define ROW_PREAL(vr, name, caus, desc, unit, start, lo, hi, lv) {vr, name, AUV_REAL, caus, desc, unit, (double)(start), lo, hi},
#define ROW_PINT(vr, name, caus, desc, start, lv) {vr, name, AUV_INTEGER, caus, desc, "", (double)(start), AUV_NO_MIN, AUV_NO_MAX},
#define ROW_PBOOL(vr, name, caus, desc, start, lv) {vr, name, AUV_BOOLEAN, caus, desc, "", (double)(start), AUV_NO_MIN, AUV_NO_MAX},
#define ROW_PSTR(vr, name, desc) {vr, name, AUV_STRING, "parameter", desc, "", 0.0, AUV_NO_MIN, AUV_NO_MAX},
#define ROW_OREAL(vr, name, desc, unit, lv) {vr, name, AUV_REAL, "output", desc, unit, 0.0, AUV_NO_MIN, AUV_NO_MAX},
#define ROW_OBOOL(vr, name, desc, lv) {vr, name, AUV_BOOLEAN, "output", desc, "", 0.0, AUV_NO_MIN, AUV_NO_MAX},
static const auv_variable TABLE[] = {
    AUV_VARIABLES(ROW_PREAL, ROW_PINT, ROW_PBOOL, ROW_PSTR, ROW_OREAL, ROW_OBOOL)
};

int auv_variable_count(void) { return (int)(sizeof TABLE / sizeof TABLE[0]); }
const auv_variable *auv_variable_at(int i) { return (i >= 0 && i < auv_variable_count()) ? &TABLE[i] : NULL; }

const auv_variable *auv_variable_by_vr(unsigned vr, int type) {
    for (int i = 0; i < auv_variable_count(); i++)
        if (TABLE[i].vr == vr && TABLE[i].type == type) return &TABLE[i];
    return NULL;
}

/* --- getters ---------------------------------------------------------------------- */
#define GET_PREAL(vr_, name, caus, desc, unit, start, lo, hi, lv) case vr_: *value = lv; return 0;
#define GET_OREAL(vr_, name, desc, unit, lv) case vr_: *value = lv; return 0;
#define GET_NONE6(a, b, c, d, e, f)
#define GET_NONE3(a, b, c)
#define GET_NONE4(a, b, c, d)
int auv_get_real(const auv_model *m, unsigned vr, double *value) {
    switch (vr) { AUV_VARIABLES(GET_PREAL, GET_NONE6, GET_NONE6, GET_NONE3, GET_OREAL, GET_NONE4) default: return -1; }
}
#define GET_PINT(vr_, name, caus, desc, start, lv) case vr_: *value = lv; return 0;
#define GET_NONE9(a, b, c, d, e, f, g, h, i)
#define GET_NONE5(a, b, c, d, e)
int auv_get_integer(const auv_model *m, unsigned vr, int *value) {
    switch (vr) { AUV_VARIABLES(GET_NONE9, GET_PINT, GET_NONE6, GET_NONE3, GET_NONE5, GET_NONE4) default: return -1; }
}
#define GET_OBOOL(vr_, name, desc, lv) case vr_: *value = lv; return 0;
int auv_get_boolean(const auv_model *m, unsigned vr, int *value) {
    switch (vr) { AUV_VARIABLES(GET_NONE9, GET_NONE6, GET_PINT, GET_NONE3, GET_NONE5, GET_OBOOL) default: return -1; }
}

/* --- setters: parameters only before initialisation, inputs any time ---------------- */
static int refuse(auv_model *m, const char *name, const char *why) {
    snprintf(m->error, AUV_ERROR_LEN, "cannot set %s: %s", name, why);
    return -1;
}
/* The shortest %g text that reads back as x (so -0.2 prints as -0.2, and a value one ulp
 * outside a bound does not print as the bound). */
static void shortest(char *buf, size_t n, double x) {
    for (int digits = 15; digits <= 17; digits++) {
        snprintf(buf, n, "%.*g", digits, x);
        if (strtod(buf, NULL) == x) return;
    }
}
static int out_of_range(auv_model *m, const char *name, double value, double lo, double hi) {
    char v[32], a[32], b[32];
    shortest(v, sizeof v, value); shortest(a, sizeof a, lo); shortest(b, sizeof b, hi);
    snprintf(m->error, AUV_ERROR_LEN, "cannot set %s to %s: outside its range [%s, %s] (min and max in modelDescription.xml)",
             name, v, a, b);
    return AUV_OUT_OF_RANGE;
}
#define SET_PREAL(vr_, name, caus, desc, unit, start, lo, hi, lv)                           \
    case vr_:                                                                               \
        if (caus[0] == 'p' && initialized) return refuse(m, name, "parameters are fixed after initialisation"); \
        if (caus[0] == 'i' && auv_check_input(m, name, value)) return -1;                  \
        if (caus[0] == 'p' && value != value) return refuse(m, name, "value is NaN");       \
        if (value < (lo) || value > (hi)) return out_of_range(m, name, value, lo, hi);     \
        lv = value;                                                                         \
        return 0;
#define SET_OREAL(vr_, name, desc, unit, lv) case vr_: return refuse(m, name, "it is an output");
int auv_set_real(auv_model *m, unsigned vr, double value, int initialized) {
    switch (vr) { AUV_VARIABLES(SET_PREAL, GET_NONE6, GET_NONE6, GET_NONE3, SET_OREAL, GET_NONE4) default: break; }
    snprintf(m->error, AUV_ERROR_LEN, "no Real variable has value reference %u", vr);
    return -1;
}
#define SET_PINT(vr_, name, caus, desc, start, lv)                                            \
    case vr_:                                                                               \
        if (initialized) return refuse(m, name, "parameters are fixed after initialisation"); \
        lv = value;                                                                         \
        return 0;
int auv_set_integer(auv_model *m, unsigned vr, int value, int initialized) {
    switch (vr) { AUV_VARIABLES(GET_NONE9, SET_PINT, GET_NONE6, GET_NONE3, GET_NONE5, GET_NONE4) default: break; }
    snprintf(m->error, AUV_ERROR_LEN, "no Integer variable has value reference %u", vr);
    return -1;
}
#define SET_OBOOL(vr_, name, desc, lv) case vr_: return refuse(m, name, "it is an output");
int auv_set_boolean(auv_model *m, unsigned vr, int value, int initialized) {
    switch (vr) { AUV_VARIABLES(GET_NONE9, GET_NONE6, SET_PINT, GET_NONE3, GET_NONE5, SET_OBOOL) default: break; }
    snprintf(m->error, AUV_ERROR_LEN, "no Boolean variable has value reference %u", vr);
    return -1;
}

#define STR_VR(vr_, name, desc) vr_,
static const unsigned STRING_VR[] = {AUV_VARIABLES(GET_NONE9, GET_NONE6, GET_NONE6, STR_VR, GET_NONE5, GET_NONE4)};

int auv_set_string(auv_model *m, unsigned vr, const char *value, int initialized) {
    if (vr != STRING_VR[0]) {
        snprintf(m->error, AUV_ERROR_LEN, "no String variable has value reference %u", vr);
        return -1;
    }
    if (initialized) return refuse(m, "obstacles", "parameters are fixed after initialisation");
    return auv_set_obstacles(m, value);
}

const char *auv_get_string(const auv_model *m, unsigned vr) {
    if (vr != STRING_VR[0]) return NULL;
    return m->obstacles ? m->obstacles : "";
}
