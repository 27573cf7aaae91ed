/* FMI 2.0 co-simulation glue around the tidal-current model (tidal_current.c): the state
 * machine, logging and the getters and setters; no equations. The headers are the standard's,
 * taken from the fmpy package at build time, as for the AUV. The model has no state: its
 * outputs are a function of time, so a step needs no internal integration and any positive
 * communication step is exact. */
#include <math.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "fmi2Functions.h"
#include "tidal_current.h"

typedef enum { MODE_INSTANTIATED, MODE_INITIALIZATION, MODE_STEPPING, MODE_TERMINATED, MODE_ERROR } fmu_mode;

typedef struct {
    tide_model model;
    fmi2CallbackFunctions cb;
    char *instance_name;
    fmu_mode mode;
    int logging_on;
    double time;
} fmu_instance;

static void log_msg(fmu_instance *c, fmi2Status status, const char *category, const char *fmt, ...) {
    if (!c || !c->cb.logger) return;
    if (status == fmi2OK && !c->logging_on) return;
    char buf[1024];
    va_list ap;
    va_start(ap, fmt);
    vsnprintf(buf, sizeof buf, fmt, ap);
    va_end(ap);
    /* the text as the format with '%' doubled, for importers that format and those that don't */
    char esc[2 * sizeof buf];
    size_t j = 0;
    for (size_t i = 0; buf[i] && j + 2 < sizeof esc; i++) { if (buf[i] == '%') esc[j++] = '%'; esc[j++] = buf[i]; }
    esc[j] = 0;
    c->cb.logger(c->cb.componentEnvironment, c->instance_name, status, category, esc);
}

static fmi2Status error(fmu_instance *c, const char *reason) {
    log_msg(c, fmi2Error, "logStatusError", "%s", reason);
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
    if (!guid || strcmp(guid, TIDE_GUID) != 0) {
        char msg[256];
        snprintf(msg, sizeof msg, "GUID %s does not match this binary's %s: modelDescription.xml and binary are "
                 "from different builds", guid ? guid : "(null)", TIDE_GUID);
        functions->logger(functions->componentEnvironment, name, fmi2Error, "logStatusError", "%s", msg);
        return NULL;
    }
    fmu_instance *c = calloc(1, sizeof *c);
    if (!c) return NULL;
    c->cb = *functions;
    const char *n = name ? name : "tide";
    c->instance_name = malloc(strlen(n) + 1);
    if (!c->instance_name) { free(c); return NULL; }
    memcpy(c->instance_name, n, strlen(n) + 1);
    c->logging_on = logging_on;
    tide_set_defaults(&c->model);
    c->mode = MODE_INSTANTIATED;
    return c;
}

void fmi2FreeInstance(fmi2Component c) {
    fmu_instance *f = c;
    if (!f) return;
    free(f->instance_name);
    free(f);
}

fmi2Status fmi2SetupExperiment(fmi2Component c, fmi2Boolean tol_defined, fmi2Real tol, fmi2Real start,
                               fmi2Boolean stop_defined, fmi2Real stop) {
    (void)tol_defined; (void)tol; (void)stop_defined; (void)stop;
    fmu_instance *f = c;
    if (f->mode != MODE_INSTANTIATED) return error(f, "fmi2SetupExperiment is allowed only after fmi2Instantiate");
    if (!isfinite(start)) return error(f, "fmi2SetupExperiment: the start time is not finite");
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
    if (tide_check(&f->model)) { f->mode = MODE_ERROR; return error(f, f->model.error); }
    tide_evaluate(&f->model, f->time);
    f->mode = MODE_STEPPING;
    return fmi2OK;
}

fmi2Status fmi2Terminate(fmi2Component c) { ((fmu_instance *)c)->mode = MODE_TERMINATED; return fmi2OK; }

fmi2Status fmi2Reset(fmi2Component c) {
    fmu_instance *f = c;
    tide_set_defaults(&f->model);
    f->time = 0;
    f->mode = MODE_INSTANTIATED;
    return fmi2OK;
}

/* ------------------------------------------------------------------ get and set ---- */
fmi2Status fmi2GetReal(fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2Real value[]) {
    fmu_instance *f = c;
    if (before_init(f)) tide_evaluate(&f->model, f->time);  /* outputs follow parameters set so far */
    for (size_t i = 0; i < n; i++)
        if (tide_get_real(&f->model, vr[i], &value[i])) {
            log_msg(f, fmi2Error, "logStatusError", "fmi2GetReal: no Real variable has value reference %u", vr[i]);
            return fmi2Error;
        }
    return fmi2OK;
}

fmi2Status fmi2SetReal(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Real value[]) {
    fmu_instance *f = c;
    for (size_t i = 0; i < n; i++) {
        if (!before_init(f)) {
            log_msg(f, fmi2Error, "logStatusError",
                    "fmi2SetReal: value reference %u is a fixed parameter: set it before fmi2ExitInitializationMode", vr[i]);
            return fmi2Error;
        }
        if (tide_set_real(&f->model, vr[i], value[i])) {
            log_msg(f, fmi2Error, "logStatusError", "fmi2SetReal: no Real parameter has value reference %u", vr[i]);
            return fmi2Error;
        }
    }
    return fmi2OK;
}

static fmi2Status no_such(fmu_instance *f, const char *fn, size_t n) {
    if (n == 0) return fmi2OK;
    log_msg(f, fmi2Error, "logStatusError", "%s: this FMU has Real variables only", fn);
    return fmi2Error;
}
fmi2Status fmi2GetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2Integer value[]) { (void)vr; (void)value; return no_such(c, "fmi2GetInteger", n); }
fmi2Status fmi2GetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2Boolean value[]) { (void)vr; (void)value; return no_such(c, "fmi2GetBoolean", n); }
fmi2Status fmi2GetString(fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2String value[]) { (void)vr; (void)value; return no_such(c, "fmi2GetString", n); }
fmi2Status fmi2SetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Integer value[]) { (void)vr; (void)value; return no_such(c, "fmi2SetInteger", n); }
fmi2Status fmi2SetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Boolean value[]) { (void)vr; (void)value; return no_such(c, "fmi2SetBoolean", n); }
fmi2Status fmi2SetString(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2String value[]) { (void)vr; (void)value; return no_such(c, "fmi2SetString", n); }

/* ------------------------------------------------------------------- stepping ---- */
fmi2Status fmi2DoStep(fmi2Component c, fmi2Real t, fmi2Real h, fmi2Boolean no_prior) {
    (void)no_prior;
    fmu_instance *f = c;
    if (f->mode != MODE_STEPPING) return error(f, "fmi2DoStep called before fmi2ExitInitializationMode or after termination");
    if (!(h > 0) || !isfinite(h)) {
        log_msg(f, fmi2Error, "logStatusError", "communication step %.17g s: must be positive and finite", h);
        return fmi2Error;
    }
    if (fabs(t - f->time) > 1e-9 * fmax(1.0, fabs(t))) {
        log_msg(f, fmi2Error, "logStatusError", "fmi2DoStep at t = %.17g s, but the FMU is at t = %.17g s", t, f->time);
        return fmi2Error;
    }
    f->time = t + h;
    tide_evaluate(&f->model, f->time);
    return fmi2OK;
}

fmi2Status fmi2CancelStep(fmi2Component c) { return error(c, "fmi2CancelStep: steps are never asynchronous"); }

fmi2Status fmi2GetStatus(fmi2Component c, const fmi2StatusKind s, fmi2Status *value) { (void)s; (void)c; *value = fmi2OK; return fmi2OK; }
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
    return error(c, "fmi2SetRealInputDerivatives: the FMU has no inputs");
}
fmi2Status fmi2GetRealOutputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Integer order[], fmi2Real value[]) {
    (void)vr; (void)n; (void)order; (void)value;
    return error(c, "fmi2GetRealOutputDerivatives: maxOutputDerivativeOrder is 0");
}
fmi2Status fmi2GetDirectionalDerivative(fmi2Component c, const fmi2ValueReference u[], size_t nu, const fmi2ValueReference z[], size_t nz, const fmi2Real dv[], fmi2Real df[]) {
    (void)u; (void)nu; (void)z; (void)nz; (void)dv; (void)df;
    return error(c, "fmi2GetDirectionalDerivative: providesDirectionalDerivative is false");
}

/* canGetAndSetFMUstate is false: the state is the time alone, and no importer here needs it */
fmi2Status fmi2GetFMUstate(fmi2Component c, fmi2FMUstate *state) { (void)state; return error(c, "fmi2GetFMUstate: canGetAndSetFMUstate is false"); }
fmi2Status fmi2SetFMUstate(fmi2Component c, fmi2FMUstate state) { (void)state; return error(c, "fmi2SetFMUstate: canGetAndSetFMUstate is false"); }
fmi2Status fmi2FreeFMUstate(fmi2Component c, fmi2FMUstate *state) { (void)state; return error(c, "fmi2FreeFMUstate: canGetAndSetFMUstate is false"); }
fmi2Status fmi2SerializedFMUstateSize(fmi2Component c, fmi2FMUstate state, size_t *size) { (void)state; (void)size; return error(c, "fmi2SerializedFMUstateSize: canSerializeFMUstate is false"); }
fmi2Status fmi2SerializeFMUstate(fmi2Component c, fmi2FMUstate state, fmi2Byte bytes[], size_t size) { (void)state; (void)bytes; (void)size; return error(c, "fmi2SerializeFMUstate: canSerializeFMUstate is false"); }
fmi2Status fmi2DeSerializeFMUstate(fmi2Component c, const fmi2Byte bytes[], size_t size, fmi2FMUstate *state) { (void)bytes; (void)size; (void)state; return error(c, "fmi2DeSerializeFMUstate: canSerializeFMUstate is false"); }
