/* Variables by value reference (see auv_variables.h for the table). */
#ifndef MAPLESS_AUV_ACCESS_H
#define MAPLESS_AUV_ACCESS_H

#include "auv_model.h"

#if defined(_WIN32)
#define AUV_EXPORT __declspec(dllexport)
#else
#define AUV_EXPORT __attribute__((visibility("default")))
#endif

enum { AUV_REAL = 0, AUV_INTEGER = 1, AUV_BOOLEAN = 2, AUV_STRING = 3 };

/* A setter's result for a value outside the variable's min/max (other refusals are -1): the FMU
 * answers it with fmi2Discard, the instance unchanged. */
#define AUV_OUT_OF_RANGE (-2)

typedef struct {
    unsigned vr;
    const char *name;
    int type;
    const char *causality;   /* "parameter", "input" or "output" */
    const char *description;
    const char *unit;        /* "" when dimensionless or not Real */
    double start;            /* parameters and inputs */
    double min, max;         /* FMI min and max (inclusive); +-HUGE_VAL when unbounded */
} auv_variable;

AUV_EXPORT int auv_variable_count(void);
AUV_EXPORT const auv_variable *auv_variable_at(int i);
const auv_variable *auv_variable_by_vr(unsigned vr, int type);

/* 0 on success; -1 (or AUV_OUT_OF_RANGE) with the reason in m->error (setters), -1 for an
 * unknown reference (getters). */
int auv_get_real(const auv_model *m, unsigned vr, double *value);
int auv_get_integer(const auv_model *m, unsigned vr, int *value);
int auv_get_boolean(const auv_model *m, unsigned vr, int *value);
const char *auv_get_string(const auv_model *m, unsigned vr);
int auv_set_real(auv_model *m, unsigned vr, double value, int initialized);
int auv_set_integer(auv_model *m, unsigned vr, int value, int initialized);
int auv_set_boolean(auv_model *m, unsigned vr, int value, int initialized);
int auv_set_string(auv_model *m, unsigned vr, const char *value, int initialized);

#endif
