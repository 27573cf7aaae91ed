/* FMI 2.0 co-simulation glue around the AUV model (auv_model.c). Only the FMI state machine,
 * start values, logging and state serialisation live here; the model's equations do not. The
 * headers are the standard's, taken from the fmpy package at build time.
 *
 * Start values. FMI 2.0 (section 2.2.7, "start") has the FMU itself hold the start values that
 * its modelDescription.xml declares. An FMU written for a scenario declares that scenario's
 * world, obstacles and pose, so the one binary cannot carry them compiled in: `mapless fmu`
 * writes every declared start value to resources/start_values.txt as well, and fmi2Instantiate
 * reads it from fmuResourceLocation (section 2.1.5) before anything else. The FMU's GUID is the
 * RFC 4122 name-based (version 5) UUID of that file's bytes in the namespace of this binary's
 * own GUID (AUV_GUID, a hash of the sources): a changed start value changes the GUID, and a
 * modelDescription.xml, resources folder and binary that do not belong together are refused. */
#include <math.h>
#include <stdarg.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "fmi2Functions.h"
#include "auv_access.h"
#include "auv_guid.h"
#include "auv_model.h"
#include "auv_sha1.h"

#define START_VALUES_FILE "start_values.txt"
#define START_VALUES_MAX_BYTES (64L << 20)

typedef enum { MODE_INSTANTIATED, MODE_INITIALIZATION, MODE_STEPPING, MODE_TERMINATED, MODE_ERROR } fmu_mode;

typedef struct {
    auv_model model;
    fmi2CallbackFunctions cb;
    char *instance_name;
    fmu_mode mode;
    int logging_on;
    double time;
    char *start_values;       /* resources/start_values.txt as read, re-applied by fmi2Reset */
    int outputs_stale;        /* before initialisation: a parameter or input changed since the
                                 initial outputs were last computed */
} fmu_instance;

typedef struct {
    auv_state s;
    auv_inputs in;
    double time;
    fmu_mode mode;
} fmu_snapshot;

/* A serialised state: this header, the snapshot, then the SHA-1 of AUV_GUID, header and snapshot
 * (bytes from another build, a truncated copy or noise are refused, not restored). */
#define STATE_MAGIC "mlAUVst"
#define STATE_VERSION 1u
typedef struct {
    char magic[8];
    uint32_t version;
    uint32_t payload_size;
} state_header;
#define STATE_BYTES (sizeof(state_header) + sizeof(fmu_snapshot) + 20)

/* The logger is printf-style (FMI 2.0 section 2.1.5: the message is a format for the arguments
 * that follow). The text is formatted here and passed as the format with '%' doubled and no
 * arguments, which reads the same to importers that format and to those that print it as is. */
static void vemit(const fmi2CallbackFunctions *cb, const char *name, fmi2Status status, const char *category,
                  const char *fmt, va_list ap) {
    if (!cb || !cb->logger) return;
    char buf[1024];
    vsnprintf(buf, sizeof buf, fmt, ap);
    char esc[2 * sizeof buf];
    size_t j = 0;
    for (size_t i = 0; buf[i] && j + 2 < sizeof esc; i++) { if (buf[i] == '%') esc[j++] = '%'; esc[j++] = buf[i]; }
    esc[j] = 0;
    cb->logger(cb->componentEnvironment, name, status, category, esc);
}

static void emit(const fmi2CallbackFunctions *cb, const char *name, fmi2Status status, const char *category,
                 const char *fmt, ...) {
    va_list ap;
    va_start(ap, fmt);
    vemit(cb, name, status, category, fmt, ap);
    va_end(ap);
}

static void log_msg(fmu_instance *c, fmi2Status status, const char *category, const char *fmt, ...) {
    if (!c) return;
    if (status == fmi2OK && !c->logging_on) return;
    va_list ap;
    va_start(ap, fmt);
    vemit(&c->cb, c->instance_name, status, category, fmt, ap);
    va_end(ap);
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

/* ------------------------------------------------------------------ start values ---- */
static int hexval(char ch) {
    if (ch >= '0' && ch <= '9') return ch - '0';
    if (ch >= 'a' && ch <= 'f') return ch - 'a' + 10;
    if (ch >= 'A' && ch <= 'F') return ch - 'A' + 10;
    return -1;
}

/* The file path of `file` in the resources folder named by fmuResourceLocation: a file URI
 * (RFC 8089: file:///abs, file://localhost/abs or file:/abs, percent-encoded), or a plain path
 * as some importers pass. Returns a malloc'd path, or NULL. */
static char *resource_file(const char *location, const char *file) {
    const char *p = location;
    if (strncmp(p, "file://localhost/", 17) == 0) p += 16;
    else if (strncmp(p, "file:///", 8) == 0) p += 7;
    else if (strncmp(p, "file:/", 6) == 0) p += 5;
#if defined(_WIN32)
    if (p != location && p[0] == '/' && p[1] && p[2] == ':') p++; /* file:///C:/... */
#endif
    size_t n = strlen(p);
    char *out = malloc(n + strlen(file) + 2);
    if (!out) return NULL;
    size_t j = 0;
    for (size_t i = 0; i < n; i++) {
        int hi, lo;
        if (p != location && p[i] == '%' && i + 2 < n && (hi = hexval(p[i + 1])) >= 0 && (lo = hexval(p[i + 2])) >= 0) {
            out[j++] = (char)(hi * 16 + lo);
            i += 2;
        } else {
            out[j++] = p[i];
        }
    }
    if (j == 0 || (out[j - 1] != '/' && out[j - 1] != '\\')) out[j++] = '/';
    strcpy(out + j, file);
    return out;
}

/* The whole file, NUL-terminated; NULL with the reason in err. */
static char *read_text(const char *path, char *err, size_t err_len) {
    FILE *f = fopen(path, "rb");
    if (!f) { snprintf(err, err_len, "cannot open %s", path); return NULL; }
    char *text = NULL;
    long size = -1;
    if (fseek(f, 0, SEEK_END) == 0) size = ftell(f);
    if (size < 0 || size > START_VALUES_MAX_BYTES || fseek(f, 0, SEEK_SET) != 0) {
        snprintf(err, err_len, "cannot read %s (size %ld bytes; at most %ld)", path, size, START_VALUES_MAX_BYTES);
    } else if (!(text = malloc((size_t)size + 1))) {
        snprintf(err, err_len, "out of memory reading %s", path);
    } else if (fread(text, 1, (size_t)size, f) != (size_t)size) {
        snprintf(err, err_len, "cannot read %s", path);
        free(text);
        text = NULL;
    } else {
        text[size] = 0;
    }
    fclose(f);
    return text;
}

static const auv_variable *variable_named(const char *name) {
    for (int i = 0; i < auv_variable_count(); i++)
        if (strcmp(auv_variable_at(i)->name, name) == 0) return auv_variable_at(i);
    return NULL;
}

/* One "name value" line of start_values.txt on the model; 0, or -1 with the reason in err. */
static int apply_start_value(auv_model *m, const char *name, const char *value, char *err, size_t err_len) {
    const auv_variable *v = variable_named(name);
    char *end;
    int rc;
    if (!v) { snprintf(err, err_len, "no variable is named '%s'", name); return -1; }
    if (strcmp(v->causality, "output") == 0) { snprintf(err, err_len, "%s is an output: it has no start value", name); return -1; }
    switch (v->type) {
    case AUV_REAL: {
        double x = strtod(value, &end);
        if (end == value || *end) { snprintf(err, err_len, "%s: '%s' is not a number", name, value); return -1; }
        rc = auv_set_real(m, v->vr, x, 0);
        break;
    }
    case AUV_INTEGER: {
        long x = strtol(value, &end, 10);
        if (end == value || *end || x < INT32_MIN || x > INT32_MAX) { snprintf(err, err_len, "%s: '%s' is not an integer", name, value); return -1; }
        rc = auv_set_integer(m, v->vr, (int)x, 0);
        break;
    }
    case AUV_BOOLEAN:
        if (strcmp(value, "true") && strcmp(value, "false")) { snprintf(err, err_len, "%s: '%s' is not true or false", name, value); return -1; }
        rc = auv_set_boolean(m, v->vr, value[0] == 't', 0);
        break;
    default:
        rc = auv_set_string(m, v->vr, value, 0);
    }
    if (rc) { snprintf(err, err_len, "%s", m->error); return -1; }
    return 0;
}

/* Every line of start_values.txt ('#' starts a comment line); 0, or -1 with the reason in err. */
static int apply_start_values(auv_model *m, const char *text, char *err, size_t err_len) {
    int line_no = 0;
    for (const char *p = text; *p;) {
        const char *eol = strchr(p, '\n');
        size_t n = eol ? (size_t)(eol - p) : strlen(p);
        line_no++;
        if (n > 0 && p[n - 1] == '\r') n--;
        if (n > 0 && p[0] != '#') {
            char *line = malloc(n + 1);
            if (!line) { snprintf(err, err_len, "out of memory"); return -1; }
            memcpy(line, p, n);
            line[n] = 0;
            char *space = strchr(line, ' ');
            const char *value = "";
            if (space) { *space = 0; value = space + 1; }
            char why[AUV_ERROR_LEN];
            int rc = apply_start_value(m, line, value, why, sizeof why);
            free(line);
            if (rc) { snprintf(err, err_len, START_VALUES_FILE " line %d: %s", line_no, why); return -1; }
        }
        p += eol ? (size_t)(eol - p) + 1 : n;
    }
    return 0;
}

/* The model with the table's defaults and then the FMU's start values over them. */
static int set_start(auv_model *m, const char *start_values, char *err, size_t err_len) {
    auv_free(m);
    auv_set_defaults(m);
    auv_set_obstacles(m, "");
    return apply_start_values(m, start_values, err, err_len);
}

fmi2Component fmi2Instantiate(fmi2String name, fmi2Type type, fmi2String guid, fmi2String location,
                              const fmi2CallbackFunctions *functions, fmi2Boolean visible, fmi2Boolean logging_on) {
    (void)visible;
    if (!functions || !functions->logger) return NULL;
    if (!name) name = "auv";
    if (type != fmi2CoSimulation) {
        emit(functions, name, fmi2Error, "logStatusError", "this FMU supports co-simulation only");
        return NULL;
    }
    if (!location || !*location) {
        emit(functions, name, fmi2Error, "logStatusError",
             "fmuResourceLocation is empty: the FMU's start values are in its resources/" START_VALUES_FILE
             "; pass the URI of the unzipped FMU's resources folder (FMI 2.0 section 2.1.5)");
        return NULL;
    }
    char err[AUV_ERROR_LEN + 64];
    char *path = resource_file(location, START_VALUES_FILE);
    char *text = path ? read_text(path, err, sizeof err) : NULL;
    if (!path) snprintf(err, sizeof err, "out of memory");
    free(path);
    if (!text) {
        emit(functions, name, fmi2Error, "logStatusError", "start values (fmuResourceLocation '%s'): %s", location, err);
        return NULL;
    }
    unsigned char ns[16];
    char expected[39];
    auv_uuid_parse(AUV_GUID, ns);
    auv_uuid5(ns, text, strlen(text), expected);
    if (!guid || strcmp(guid, expected) != 0) {
        emit(functions, name, fmi2Error, "logStatusError",
             "GUID '%s' does not match '%s', the GUID of this binary (%s) with these resources/" START_VALUES_FILE
             ": modelDescription.xml, resources and binary are from different builds",
             guid ? guid : "(null)", expected, AUV_GUID);
        free(text);
        return NULL;
    }
    fmu_instance *c = calloc(1, sizeof *c);
    if (!c) { free(text); return NULL; }
    c->cb = *functions;
    c->instance_name = strdup(name);
    c->logging_on = logging_on;
    c->start_values = text;
    c->outputs_stale = 1;
    if (set_start(&c->model, c->start_values, err, sizeof err)) {
        emit(functions, name, fmi2Error, "logStatusError", "%s", err);
        fmi2FreeInstance(c);
        return NULL;
    }
    c->mode = MODE_INSTANTIATED;
    return c;
}

void fmi2FreeInstance(fmi2Component c) {
    fmu_instance *f = c;
    if (!f) return;
    auv_free(&f->model);
    free(f->instance_name);
    free(f->start_values);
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
    char err[AUV_ERROR_LEN + 64];
    if (set_start(&f->model, f->start_values, err, sizeof err)) { f->mode = MODE_ERROR; return error(f, err); }
    f->time = 0;
    f->outputs_stale = 1;
    f->mode = MODE_INSTANTIATED;
    return fmi2OK;
}

/* ------------------------------------------------------------------ get and set ---- */
/* Before initialisation the outputs are the initial unknowns of the start values (FMI 2.0
 * section 2.2.8: computed on request in initialization mode), not zeros. */
static fmi2Status fresh_initial_outputs(fmu_instance *f, const fmi2ValueReference vr[], size_t n, int type) {
    if (!before_init(f) || !f->outputs_stale) return fmi2OK;
    for (size_t i = 0; i < n; i++) {
        const auv_variable *v = auv_variable_by_vr(vr[i], type);
        if (v && strcmp(v->causality, "output") == 0) {
            if (auv_init(&f->model)) return error(f, f->model.error);
            f->outputs_stale = 0;
            break;
        }
    }
    return fmi2OK;
}

fmi2Status fmi2GetReal(fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2Real value[]) {
    fmu_instance *f = c;
    if (fresh_initial_outputs(f, vr, n, AUV_REAL) != fmi2OK) return fmi2Error;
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
    if (fresh_initial_outputs(f, vr, n, AUV_BOOLEAN) != fmi2OK) return fmi2Error;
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

/* A setter's refusal leaves the instance as it was (the values before the refused one are
 * undone): a value outside min/max is answered with fmi2Discard (FMI 3.0 section 2.2.3 names
 * min/max violation as its use; the importer may go on with another value), anything else with
 * fmi2Error. */
typedef struct { auv_params p; auv_inputs in; } settable;

static fmi2Status refused(fmu_instance *f, const settable *before, int rc) {
    f->model.p = before->p;
    f->model.in = before->in;
    log_msg(f, rc == AUV_OUT_OF_RANGE ? fmi2Discard : fmi2Error, "logStatusError", "%s", f->model.error);
    return rc == AUV_OUT_OF_RANGE ? fmi2Discard : fmi2Error;
}

#define SETTER(fn, ctype, setter, conv)                                                          \
    fmi2Status fn(fmi2Component c, const fmi2ValueReference vr[], size_t n, const ctype value[]) { \
        fmu_instance *f = c;                                                                     \
        settable before = {f->model.p, f->model.in};                                             \
        for (size_t i = 0; i < n; i++) {                                                         \
            int rc = setter(&f->model, vr[i], conv(value[i]), !before_init(f));                  \
            if (rc) return refused(f, &before, rc);                                              \
        }                                                                                        \
        if (before_init(f)) f->outputs_stale = 1;                                                \
        return fmi2OK;                                                                           \
    }
#define AS_IS(x) (x)
#define AS_BOOL(x) ((x) != fmi2False)
SETTER(fmi2SetReal, fmi2Real, auv_set_real, AS_IS)
SETTER(fmi2SetInteger, fmi2Integer, auv_set_integer, AS_IS)
SETTER(fmi2SetBoolean, fmi2Boolean, auv_set_boolean, AS_BOOL)
SETTER(fmi2SetString, fmi2String, auv_set_string, AS_IS)

/* ------------------------------------------------------------------- stepping ---- */
fmi2Status fmi2DoStep(fmi2Component c, fmi2Real t, fmi2Real h, fmi2Boolean no_prior) {
    (void)no_prior;
    fmu_instance *f = c;
    if (f->mode != MODE_STEPPING) return error(f, "fmi2DoStep called before fmi2ExitInitializationMode or after termination");
    double dt = f->model.p.internal_step, k = h / dt;
    if (h > f->model.p.max_communication_step) {
        log_msg(f, fmi2Error, "logStatusError",
                "communication step %.17g s is longer than max_communication_step = %.17g s (a parameter): "
                "take shorter steps or raise it", h, f->model.p.max_communication_step);
        return fmi2Error;
    }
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

static void state_digest(const state_header *h, const fmu_snapshot *s, unsigned char out[20]) {
    auv_sha1 c;
    auv_sha1_init(&c);
    auv_sha1_update(&c, AUV_GUID, strlen(AUV_GUID));
    auv_sha1_update(&c, h, sizeof *h);
    auv_sha1_update(&c, s, sizeof *s);
    auv_sha1_final(&c, out);
}

fmi2Status fmi2SerializedFMUstateSize(fmi2Component c, fmi2FMUstate state, size_t *size) {
    (void)c; (void)state;
    *size = STATE_BYTES;
    return fmi2OK;
}

fmi2Status fmi2SerializeFMUstate(fmi2Component c, fmi2FMUstate state, fmi2Byte bytes[], size_t size) {
    if (size < STATE_BYTES) return error(c, "fmi2SerializeFMUstate: buffer too small");
    state_header h;
    memset(&h, 0, sizeof h);
    memcpy(h.magic, STATE_MAGIC, sizeof h.magic);
    h.version = STATE_VERSION;
    h.payload_size = (uint32_t)sizeof(fmu_snapshot);
    unsigned char digest[20];
    state_digest(&h, state, digest);
    memcpy(bytes, &h, sizeof h);
    memcpy(bytes + sizeof h, state, sizeof(fmu_snapshot));
    memcpy(bytes + sizeof h + sizeof(fmu_snapshot), digest, sizeof digest);
    return fmi2OK;
}

fmi2Status fmi2DeSerializeFMUstate(fmi2Component c, const fmi2Byte bytes[], size_t size, fmi2FMUstate *state) {
    fmu_instance *f = c;
    state_header h;
    if (size != STATE_BYTES) {
        log_msg(f, fmi2Error, "logStatusError", "fmi2DeSerializeFMUstate: %zu bytes, but this binary's states are %zu",
                size, (size_t)STATE_BYTES);
        return fmi2Error;
    }
    memcpy(&h, bytes, sizeof h);
    if (memcmp(h.magic, STATE_MAGIC, sizeof h.magic) != 0)
        return error(f, "fmi2DeSerializeFMUstate: not a mapless_auv state (no header)");
    if (h.version != STATE_VERSION || h.payload_size != sizeof(fmu_snapshot)) {
        log_msg(f, fmi2Error, "logStatusError", "fmi2DeSerializeFMUstate: state version %u of %u bytes, this binary's is %u of %zu",
                h.version, h.payload_size, STATE_VERSION, sizeof(fmu_snapshot));
        return fmi2Error;
    }
    fmu_snapshot *s = malloc(sizeof *s);
    if (!s) return error(f, "fmi2DeSerializeFMUstate: out of memory");
    memcpy(s, bytes + sizeof h, sizeof *s);
    unsigned char digest[20];
    state_digest(&h, s, digest);
    if (memcmp(digest, bytes + sizeof h + sizeof *s, sizeof digest) != 0 || s->mode < MODE_INSTANTIATED || s->mode > MODE_ERROR) {
        free(s);
        return error(f, "fmi2DeSerializeFMUstate: checksum mismatch: the bytes are corrupt or from another build");
    }
    *state = s;
    return fmi2OK;
}
