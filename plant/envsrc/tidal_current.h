/* The tidal-current source of the co-simulation (mapless cosim): the water current at one
 * point as a mean flow plus one tidal-current ellipse, the standard harmonic description of a
 * tidal stream (semi-major and semi-minor axis, inclination, phase). The equations are in
 * tidal_current.c, Eq. (C1)-(C3) of docs/cosim.md; this header holds the one table of the
 * model's variables, from which the FMU's modelDescription.xml is generated
 * (mapless.cosim.current reads it through tide_variable_*()).
 *
 * PARAM(vr, name, description, unit, start, field)   parameters (fixed)
 * OUT(vr, name, description, unit, field)             outputs
 */
#ifndef MAPLESS_TIDAL_CURRENT_H
#define MAPLESS_TIDAL_CURRENT_H

#if defined(_WIN32)
#define TIDE_EXPORT __declspec(dllexport)
#else
#define TIDE_EXPORT __attribute__((visibility("default")))
#endif

#define TIDE_VARIABLES(PARAM, OUT) \
    OUT(100, "current_north", "water current, north component (earth frame)", "m/s", m->out.current_north) \
    OUT(101, "current_east", "water current, east component (earth frame)", "m/s", m->out.current_east) \
    OUT(102, "current_speed", "water current speed", "m/s", m->out.current_speed) \
    OUT(103, "current_direction_deg", "direction the current flows towards, clockwise from north, [0, 360)", "deg", m->out.current_direction_deg) \
    PARAM(200, "mean_north", "mean (residual) current, north component, Eq. (C2)", "m/s", 0.0, m->p.mean_north) \
    PARAM(201, "mean_east", "mean (residual) current, east component, Eq. (C2)", "m/s", 0.0, m->p.mean_east) \
    PARAM(202, "semi_major", "tidal ellipse semi-major axis: the largest tidal speed, Eq. (C1)", "m/s", 0.25, m->p.semi_major) \
    PARAM(203, "semi_minor", "tidal ellipse semi-minor axis, positive when the current turns counter-clockwise, |semi_minor| <= semi_major (0: a rectilinear, reversing tide), Eq. (C1)", "m/s", 0.0, m->p.semi_minor) \
    PARAM(204, "inclination_deg", "direction of the major axis (flood), clockwise from north, Eq. (C2)", "deg", 0.0, m->p.inclination_deg) \
    PARAM(205, "phase_deg", "phase lag g of the tidal stream at time 0, Eq. (C1)", "deg", 0.0, m->p.phase_deg) \
    PARAM(206, "period", "tidal period (M2, the principal lunar semi-diurnal constituent: 12.4206 h)", "s", 44714.164, m->p.period)

typedef struct {
    double mean_north, mean_east, semi_major, semi_minor, inclination_deg, phase_deg, period;
} tide_parameters;

typedef struct {
    double current_north, current_east, current_speed, current_direction_deg;
} tide_outputs;

typedef struct {
    tide_parameters p;
    tide_outputs out;
    char error[256];
} tide_model;

typedef struct {
    unsigned vr;
    const char *name;
    const char *causality;   /* "parameter" or "output" */
    const char *description;
    const char *unit;
    double start;            /* parameters */
} tide_variable;

TIDE_EXPORT int tide_variable_count(void);
TIDE_EXPORT const tide_variable *tide_variable_at(int i);
TIDE_EXPORT const char *tide_guid(void);

void tide_set_defaults(tide_model *m);
/* 0 when the parameters describe a tidal ellipse; -1 with the reason in m->error */
int tide_check(tide_model *m);
/* the outputs at time t (s), Eq. (C1)-(C3) */
void tide_evaluate(tide_model *m, double t);
/* 0 on success; -1 for an unknown reference (or, for the setter, an output) */
int tide_get_real(const tide_model *m, unsigned vr, double *value);
int tide_set_real(tide_model *m, unsigned vr, double value);

#endif
