/* FMI 2.0 co-simulation glue around the AUV model (auv_model.c). Only the FMI state machine,
 * logging and state serialisation live here; the model's equations do not. The headers are
 * the standard's, taken from the fmpy package at build time. */
#include <math.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "fmi2Functions.h"
#include "auv_access.h"
#include "auv_model.h"

typedef enum { MODE_INSTANTIATED, MODE_INITIALIZATION, MODE_STEPPING, MODE_TERMINATED, MODE_ERROR } fmu_mode;

typedef struct {
    auv_model model;
    fmi2CallbackFunctions cb;
    char *instance_name;
    fmu_mode mode;
    int logging_on;
    double time;
} fmu_instance;

typedef struct {
    auv_state s;
    auv_inputs in;
    double time;
    fmu_mode mode;
} fmu_snapshot;

static void log_msg(fmu_instance *c, fmi2Status status, const char *category, const char *fmt, ...) {
    if (!c || !c->cb.logger) return;
    if (status == fmi2OK && !c->logging_on) return;
    char buf[1024];
    va_list ap;
    va_start(ap, fmt);
    vsnprintf(buf, sizeof buf, fmt, ap);
    va_end(ap);
    /* pass the text as the format with '%' doubled, for importers that format and those that don't */
    char esc[2 * sizeof buf];
    size_t j = 0;
    for (size_t i = 0; buf[i] && j + 2 < sizeof esc; i++) { if (buf[i] == '%') esc[j++] = '%'; esc[j++] = buf[i]; }
    esc[j] = 0;
    c->cb.logger(c->cb.componentEnvironment, c->instance_name, status, category, esc);
}

static fmi2Status error(fmu_instance *c, const char *fmt_reason) {
    log_msg(c, fmi2Error, "logStatusError", "%s", fmt_reason);
    return fmi2Error;
}

static int before_init(const fmu_instance *c) { return c->mode == MODE_INSTANTIATED || c->mode == MODE_INITIALIZATION; }

const char *fmi2GetTypesPlatform(void) { return fmi2TypesPlatform; }
const char *fmi2GetVersion(void) { return fmi2Version; }

fmi2Status fmi2SetDebugLogging(fmi2Component c, fmi2Boolean on, size_t n, const fmi2String categories[]) {
    (void)n; (void)categories;
    ((fmu_instance *)c)->logging_on = on;
    return fmi2OK;
}

fmi2Component fmi2Instantiate(fmi2String name, fmi2Type type, fmi2String guid, fmi2String location,
                              const fmi2CallbackFunctions *functions, fmi2Boolean visible, fmi2Boolean logging_on) {
    (void)location; (void)visible;
    if (!functions || !functions->logger) return NULL;
    if (type != fmi2CoSimulation) {
        functions->logger(functions->componentEnvironment, name, fmi2Error, "logStatusError",
                          "this FMU supports co-simulation only");
        return NULL;
    }
    if (!guid || strcmp(guid, AUV_GUID) != 0) {
        functions->logger(functions->componentEnvironment, name, fmi2Error, "logStatusError",
                          "GUID '%s' does not match this binary's '%s': modelDescription.xml and binary are from different builds",
                          guid ? guid : "(null)", AUV_GUID);
        return NULL;
    }
    fmu_instance *c = calloc(1, sizeof *c);
    if (!c) return NULL;
    c->cb = *functions;
    c->instance_name = strdup(name ? name : "auv");
    c->logging_on = logging_on;
    auv_set_defaults(&c->model);
    auv_set_obstacles(&c->model, "");
    c->mode = MODE_INSTANTIATED;
    return c;
}

void fmi2FreeInstance(fmi2Component c) {
    fmu_instance *f = c;
    if (!f) return;
    auv_free(&f->model);
    free(f->instance_name);
    free(f);
}

fmi2Status fmi2SetupExperiment(fmi2Component c, fmi2Boolean tol_defined, fmi2Real tol, fmi2Real start,
                               fmi2Boolean stop_defined, fmi2Real stop) {
    (void)tol_defined; (void)tol; (void)stop_defined; (void)stop;
    fmu_instance *f = c;
    if (f->mode != MODE_INSTANTIATED) return error(f, "fmi2SetupExperiment is allowed only after fmi2Instantiate");
    f->time = start;
    return fmi2OK;
}

fmi2Status fmi2EnterInitializationMode(fmi2Component c) {
    fmu_instance *f = c;
    if (f->mode != MODE_INSTANTIATED) return error(f, "fmi2EnterInitializationMode is allowed only after fmi2Instantiate");
    f->mode = MODE_INITIALIZATION;
    return fmi2OK;
}

fmi2Status fmi2ExitInitializationMode(fmi2Component c) {
    fmu_instance *f = c;
    if (f->mode != MODE_INITIALIZATION) return error(f, "fmi2ExitInitializationMode called outside initialization mode");
    if (auv_init(&f->model)) { f->mode = MODE_ERROR; return error(f, f->model.error); }
    f->mode = MODE_STEPPING;
    return fmi2OK;
}

fmi2Status fmi2Terminate(fmi2Component c) { ((fmu_instance *)c)->mode = MODE_TERMINATED; return fmi2OK; }

fmi2Status fmi2Reset(fmi2Component c) {
    fmu_instance *f = c;
    auv_free(&f->model);
    auv_set_defaults(&f->model);
    auv_set_obstacles(&f->model, "");
    f->time = 0;
    f->mode = MODE_INSTANTIATED;
    return fmi2OK;
}

/* ------------------------------------------------------------------ get and set ---- */
fmi2Status fmi2GetReal(fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2Real value[]) {
    fmu_instance *f = c;
    for (size_t i = 0; i < n; i++)
        if (auv_get_real(&f->model, vr[i], &value[i])) {
            log_msg(f, fmi2Error, "logStatusError", "fmi2GetReal: no Real variable has value reference %u", vr[i]);
            return fmi2Error;
        }
    return fmi2OK;
}

fmi2Status fmi2GetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2Integer value[]) {
    fmu_instance *f = c;
    for (size_t i = 0; i < n; i++)
        if (auv_get_integer(&f->model, vr[i], &value[i])) {
            log_msg(f, fmi2Error, "logStatusError", "fmi2GetInteger: no Integer variable has value reference %u", vr[i]);
            return fmi2Error;
        }
    return fmi2OK;
}

fmi2Status fmi2GetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2Boolean value[]) {
    fmu_instance *f = c;
    for (size_t i = 0; i < n; i++) {
        int v;
        if (auv_get_boolean(&f->model, vr[i], &v)) {
            log_msg(f, fmi2Error, "logStatusError", "fmi2GetBoolean: no Boolean variable has value reference %u", vr[i]);
            return fmi2Error;
        }
        value[i] = v ? fmi2True : fmi2False;
    }
    return fmi2OK;
}

fmi2Status fmi2GetString(fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2String value[]) {
    fmu_instance *f = c;
    for (size_t i = 0; i < n; i++) {
        value[i] = auv_get_string(&f->model, vr[i]);
        if (!value[i]) {
            log_msg(f, fmi2Error, "logStatusError", "fmi2GetString: no String variable has value reference %u", vr[i]);
            return fmi2Error;
        }
    }
    return fmi2OK;
}

fmi2Status fmi2SetReal(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Real value[]) {
    fmu_instance *f = c;
    for (size_t i = 0; i < n; i++)
        if (auv_set_real(&f->model, vr[i], value[i], !before_init(f))) return error(f, f->model.error);
    return fmi2OK;
}

fmi2Status fmi2SetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Integer value[]) {
    fmu_instance *f = c;
    for (size_t i = 0; i < n; i++)
        if (auv_set_integer(&f->model, vr[i], value[i], !before_init(f))) return error(f, f->model.error);
    return fmi2OK;
}

fmi2Status fmi2SetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Boolean value[]) {
    fmu_instance *f = c;
    for (size_t i = 0; i < n; i++)
        if (auv_set_boolean(&f->model, vr[i], value[i] != fmi2False, !before_init(f))) return error(f, f->model.error);
    return fmi2OK;
}

fmi2Status fmi2SetString(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2String value[]) {
    fmu_instance *f = c;
    for (size_t i = 0; i < n; i++)
        if (auv_set_string(&f->model, vr[i], value[i], !before_init(f))) return error(f, f->model.error);
    return fmi2OK;
}

/* ------------------------------------------------------------------- stepping ---- */
fmi2Status fmi2DoStep(fmi2Component c, fmi2Real t, fmi2Real h, fmi2Boolean no_prior) {
    (void)no_prior;
    fmu_instance *f = c;
    if (f->mode != MODE_STEPPING) return error(f, "fmi2DoStep called before fmi2ExitInitializationMode or after termination");
    double dt = f->model.p.internal_step, k = h / dt;
    long long n = llround(k);
    if (!(h > 0) || n < 1 || fabs(k - (double)n) > 1e-9 * fmax(1.0, k)) {
        log_msg(f, fmi2Error, "logStatusError",
                "communication step %.17g s is not a whole multiple of the internal step %.17g s", h, dt);
        return fmi2Error;
    }
    if (fabs(t - f->time) > 1e-9 * fmax(1.0, fabs(t))) {
        log_msg(f, fmi2Error, "logStatusError", "fmi2DoStep at t = %.17g s, but the FMU is at t = %.17g s", t, f->time);
        return fmi2Error;
    }
    auv_step(&f->model, n);
    f->time = t + (double)n * dt;
    return fmi2OK;
}

fmi2Status fmi2CancelStep(fmi2Component c) { return error(c, "fmi2CancelStep: steps are never asynchronous"); }

fmi2Status fmi2GetStatus(fmi2Component c, const fmi2StatusKind s, fmi2Status *value) {
    (void)s; (void)c; *value = fmi2OK; return fmi2OK;
}
fmi2Status fmi2GetRealStatus(fmi2Component c, const fmi2StatusKind s, fmi2Real *value) {
    if (s == fmi2LastSuccessfulTime) { *value = ((fmu_instance *)c)->time; return fmi2OK; }
    return fmi2Discard;
}
fmi2Status fmi2GetIntegerStatus(fmi2Component c, const fmi2StatusKind s, fmi2Integer *value) { (void)c; (void)s; (void)value; return fmi2Discard; }
fmi2Status fmi2GetBooleanStatus(fmi2Component c, const fmi2StatusKind s, fmi2Boolean *value) {
    if (s == fmi2Terminated) { *value = fmi2False; return fmi2OK; }
    (void)c; return fmi2Discard;
}
fmi2Status fmi2GetStringStatus(fmi2Component c, const fmi2StatusKind s, fmi2String *value) { (void)c; (void)s; (void)value; return fmi2Discard; }

fmi2Status fmi2SetRealInputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Integer order[], const fmi2Real value[]) {
    (void)vr; (void)n; (void)order; (void)value;
    return error(c, "fmi2SetRealInputDerivatives: canInterpolateInputs is false");
}
fmi2Status fmi2GetRealOutputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Integer order[], fmi2Real value[]) {
    (void)vr; (void)n; (void)order; (void)value;
    return error(c, "fmi2GetRealOutputDerivatives: maxOutputDerivativeOrder is 0");
}
fmi2Status fmi2GetDirectionalDerivative(fmi2Component c, const fmi2ValueReference u[], size_t nu, const fmi2ValueReference z[], size_t nz, const fmi2Real dv[], fmi2Real df[]) {
    (void)u; (void)nu; (void)z; (void)nz; (void)dv; (void)df;
    return error(c, "fmi2GetDirectionalDerivative: providesDirectionalDerivative is false");
}

/* -------------------------------------------------------------- state save/restore ---- */
fmi2Status fmi2GetFMUstate(fmi2Component c, fmi2FMUstate *state) {
    fmu_instance *f = c;
    fmu_snapshot *s = *state ? (fmu_snapshot *)*state : malloc(sizeof *s);
    if (!s) return error(f, "fmi2GetFMUstate: out of memory");
    s->s = f->model.s; s->in = f->model.in; s->time = f->time; s->mode = f->mode;
    *state = s;
    return fmi2OK;
}

fmi2Status fmi2SetFMUstate(fmi2Component c, fmi2FMUstate state) {
    fmu_instance *f = c;
    const fmu_snapshot *s = state;
    if (!s) return error(f, "fmi2SetFMUstate: no state given");
    f->model.s = s->s; f->model.in = s->in; f->time = s->time; f->mode = s->mode;
    auv_update_outputs(&f->model);
    return fmi2OK;
}

fmi2Status fmi2FreeFMUstate(fmi2Component c, fmi2FMUstate *state) {
    (void)c;
    free(*state);
    *state = NULL;
    return fmi2OK;
}

fmi2Status fmi2SerializedFMUstateSize(fmi2Component c, fmi2FMUstate state, size_t *size) {
    (void)c; (void)state;
    *size = sizeof(fmu_snapshot);
    return fmi2OK;
}

fmi2Status fmi2SerializeFMUstate(fmi2Component c, fmi2FMUstate state, fmi2Byte bytes[], size_t size) {
    if (size < sizeof(fmu_snapshot)) return error(c, "fmi2SerializeFMUstate: buffer too small");
    memcpy(bytes, state, sizeof(fmu_snapshot));
    return fmi2OK;
}

fmi2Status fmi2DeSerializeFMUstate(fmi2Component c, const fmi2Byte bytes[], size_t size, fmi2FMUstate *state) {
    if (size != sizeof(fmu_snapshot)) return error(c, "fmi2DeSerializeFMUstate: size does not match this binary's state");
    fmu_snapshot *s = malloc(sizeof *s);
    if (!s) return error(c, "fmi2DeSerializeFMUstate: out of memory");
    memcpy(s, bytes, sizeof *s);
    *state = s;
    return fmi2OK;
}
