/* A minimal FMI 2.0 co-simulation importer written against the standard's API alone (no fmpy):
 * it loads the FMU's binary, instantiates with the GUID, runs fixed commands and prints the
 * trajectory, so a test can check that another importer gets the same numbers as fmpy.
 * usage: minimal_importer BINARY GUID RESOURCES_URI VR_SURGE VR_YAW VR_NORTH VR_EAST VR_PSI STEPS H
 * (RESOURCES_URI: fmi2Instantiate's fmuResourceLocation, the unzipped FMU's resources folder) */
#include <dlfcn.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>

#include "fmi2Functions.h"

static void logger(fmi2ComponentEnvironment env, fmi2String name, fmi2Status status, fmi2String category,
                   fmi2String message, ...) {
    (void)env; (void)category;
    va_list ap;
    va_start(ap, message);
    fprintf(stderr, "[%s %d] ", name, status);
    vfprintf(stderr, message, ap);
    fprintf(stderr, "\n");
    va_end(ap);
}

#define LOAD(T, f) T f = (T)dlsym(so, #f); if (!f) { fprintf(stderr, "missing %s\n", #f); return 2; }

int main(int argc, char **argv) {
    if (argc != 11) { fprintf(stderr, "usage: %s BINARY GUID RESOURCES_URI VR_SURGE VR_YAW VR_N VR_E VR_PSI STEPS H\n", argv[0]); return 2; }
    void *so = dlopen(argv[1], RTLD_NOW | RTLD_LOCAL);
    if (!so) { fprintf(stderr, "%s\n", dlerror()); return 2; }
    LOAD(fmi2InstantiateTYPE *, fmi2Instantiate)
    LOAD(fmi2SetupExperimentTYPE *, fmi2SetupExperiment)
    LOAD(fmi2EnterInitializationModeTYPE *, fmi2EnterInitializationMode)
    LOAD(fmi2ExitInitializationModeTYPE *, fmi2ExitInitializationMode)
    LOAD(fmi2SetRealTYPE *, fmi2SetReal)
    LOAD(fmi2GetRealTYPE *, fmi2GetReal)
    LOAD(fmi2DoStepTYPE *, fmi2DoStep)
    LOAD(fmi2TerminateTYPE *, fmi2Terminate)
    LOAD(fmi2FreeInstanceTYPE *, fmi2FreeInstance)
    fmi2CallbackFunctions cb = {logger, calloc, free, NULL, NULL};
    fmi2Component c = fmi2Instantiate("importer", fmi2CoSimulation, argv[2], argv[3], &cb, fmi2False, fmi2False);
    if (!c) return 3;
    if (fmi2SetupExperiment(c, fmi2False, 0.0, 0.0, fmi2False, 0.0) != fmi2OK) return 4;
    if (fmi2EnterInitializationMode(c) != fmi2OK || fmi2ExitInitializationMode(c) != fmi2OK) return 4;
    fmi2ValueReference in[2] = {(fmi2ValueReference)atoi(argv[4]), (fmi2ValueReference)atoi(argv[5])};
    fmi2ValueReference out[3] = {(fmi2ValueReference)atoi(argv[6]), (fmi2ValueReference)atoi(argv[7]),
                                 (fmi2ValueReference)atoi(argv[8])};
    int steps = atoi(argv[9]);
    double h = atof(argv[10]), t = 0.0;
    for (int k = 0; k < steps; k++) {
        /* the same command schedule as the test: a slalom */
        double cmd[2] = {0.9, (k / 20) % 2 ? 0.6 : -0.6};
        if (fmi2SetReal(c, in, 2, cmd) != fmi2OK) return 5;
        if (fmi2DoStep(c, t, h, fmi2True) != fmi2OK) return 6;
        t += h;
        double y[3];
        if (fmi2GetReal(c, out, 3, y) != fmi2OK) return 7;
        printf("%.17g %.17g %.17g\n", y[0], y[1], y[2]);
    }
    fmi2Terminate(c);
    fmi2FreeInstance(c);
    return 0;
}
