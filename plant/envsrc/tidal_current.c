/* The tidal current at one point: a mean flow plus one tidal-current ellipse (docs/cosim.md,
 * Eq. (C1)-(C3)); and the variable table's accessors. No FMI here (tidal_fmi2.c). */
#include <math.h>
#include <stdio.h>
#include <string.h>

#include "tidal_current.h"

static const double PI = 3.14159265358979323846;

#define ROW_PARAM(vr, name, desc, unit, start, lv) {vr, name, "parameter", desc, unit, start},
#define ROW_OUT(vr, name, desc, unit, lv) {vr, name, "output", desc, unit, 0.0},
static const tide_variable TABLE[] = {TIDE_VARIABLES(ROW_PARAM, ROW_OUT)};

int tide_variable_count(void) { return (int)(sizeof TABLE / sizeof TABLE[0]); }
const tide_variable *tide_variable_at(int i) { return (i >= 0 && i < tide_variable_count()) ? &TABLE[i] : NULL; }
const char *tide_guid(void) { return TIDE_GUID; }

#define DEFAULT_PARAM(vr, name, desc, unit, start, lv) lv = start;
#define NO_OUT(vr, name, desc, unit, lv)
void tide_set_defaults(tide_model *m) {
    memset(m, 0, sizeof *m);
    TIDE_VARIABLES(DEFAULT_PARAM, NO_OUT)
    tide_evaluate(m, 0.0);
}

#define FINITE_PARAM(vr, name, desc, unit, start, lv) \
    if (!isfinite(lv)) { snprintf(m->error, sizeof m->error, "parameter %s = %g is not finite", name, lv); return -1; }
int tide_check(tide_model *m) {
    TIDE_VARIABLES(FINITE_PARAM, NO_OUT)
    if (!(m->p.period > 0)) {
        snprintf(m->error, sizeof m->error, "parameter period = %g s: must be positive", m->p.period);
        return -1;
    }
    if (!(m->p.semi_major >= 0) || !(fabs(m->p.semi_minor) <= m->p.semi_major)) {
        snprintf(m->error, sizeof m->error,
                 "parameters semi_major = %g, semi_minor = %g m/s: need 0 <= |semi_minor| <= semi_major",
                 m->p.semi_major, m->p.semi_minor);
        return -1;
    }
    return 0;
}

void tide_evaluate(tide_model *m, double t) {
    const tide_parameters *p = &m->p;
    /* (C1) the stream along the major and the minor axis; theta = omega t - g */
    double theta = 2.0 * PI * t / p->period - p->phase_deg * PI / 180.0;
    double a = p->semi_major * cos(theta), b = p->semi_minor * sin(theta);
    /* (C2) into north/east: the major axis at the inclination (clockwise from north), the
     * minor axis 90 degrees counter-clockwise from it, (sin, -cos); plus the mean flow */
    double inc = p->inclination_deg * PI / 180.0, ci = cos(inc), si = sin(inc);
    m->out.current_north = p->mean_north + a * ci + b * si;
    m->out.current_east = p->mean_east + a * si - b * ci;
    /* (C3) speed and the direction it flows towards (the oceanographic convention); sqrt, not
     * hypot, which glibc versions at 2.35: the FMU loads on systems back to manylinux2014's 2.17 */
    m->out.current_speed = sqrt(m->out.current_north * m->out.current_north + m->out.current_east * m->out.current_east);
    double dir = atan2(m->out.current_east, m->out.current_north) * 180.0 / PI;
    m->out.current_direction_deg = dir < 0 ? dir + 360.0 : dir;
}

#define GET_PARAM(vr_, name, desc, unit, start, lv) case vr_: *value = lv; return 0;
#define GET_OUT(vr_, name, desc, unit, lv) case vr_: *value = lv; return 0;
int tide_get_real(const tide_model *m, unsigned vr, double *value) {
    switch (vr) { TIDE_VARIABLES(GET_PARAM, GET_OUT) default: return -1; }
}

#define SET_PARAM(vr_, name, desc, unit, start, lv) case vr_: lv = value; return 0;
int tide_set_real(tide_model *m, unsigned vr, double value) {
    switch (vr) { TIDE_VARIABLES(SET_PARAM, NO_OUT) default: return -1; }
}
