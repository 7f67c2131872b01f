/*
 * A co-simulation FMU of the RTG container's twist, written from the
 * paper's equations (eq. 17 and the state space of eq. 21) against the FMI
 * 2.0 headers, independently of plant-sim's code: its own integrator
 * (classical RK4 at its own internal step), its own parameter handling.
 *
 *   J phi'' + (k_c a / 2) phi' + k_l phi = M g a u / (2 l) + tau_w,
 *   J = M (a^2 + b^2) / 12,
 *
 * with u = x_s1 = -x_s2 the skew trolleys' couple. Inputs u (m), l (m),
 * tau_w (N m); outputs phi (rad), phi_dot (rad/s). The inputs are held over
 * each communication step.
 *
 * Three parameters make it misbehave on purpose, for the tests of a plant
 * that must refuse a broken FMU: fail_after_s (fmi2DoStep returns
 * fmi2Error from that time on), nan_after_s (phi becomes NaN) and
 * crash_after_s (the FMU's own code segfaults: SIGSEGV raised in
 * fmi2DoStep). All are off (negative) by default.
 *
 * Built by the tests (tests/src/fmu.rs) with the system's C compiler.
 */
#include <math.h>
#include <signal.h>
#include <stdlib.h>
#include <string.h>

#include "fmi2Functions.h"

enum {
    VR_U, VR_L, VR_TAU, VR_PHI, VR_PHI_DOT,
    VR_M, VR_G, VR_A, VR_B, VR_KL, VR_KC, VR_PHI0, VR_PHI_DOT0, VR_H,
    VR_FAIL, VR_NAN, VR_CRASH,
    VR_COUNT
};

typedef struct {
    double v[VR_COUNT];
    double time;
    const fmi2CallbackFunctions *cb;
    char name[64];
} Twist;

static double phi_ddot(const Twist *m, double phi, double rate) {
    const double M = m->v[VR_M], a = m->v[VR_A], b = m->v[VR_B];
    const double J = M * (a * a + b * b) / 12.0;
    const double drive = M * m->v[VR_G] * a * m->v[VR_U] / (2.0 * m->v[VR_L]);
    return (drive + m->v[VR_TAU] - m->v[VR_KC] * a / 2.0 * rate - m->v[VR_KL] * phi) / J;
}

static void rk4(Twist *m, double h) {
    const double p = m->v[VR_PHI], r = m->v[VR_PHI_DOT];
    const double k1p = r, k1r = phi_ddot(m, p, r);
    const double k2p = r + 0.5 * h * k1r, k2r = phi_ddot(m, p + 0.5 * h * k1p, k2p);
    const double k3p = r + 0.5 * h * k2r, k3r = phi_ddot(m, p + 0.5 * h * k2p, k3p);
    const double k4p = r + h * k3r, k4r = phi_ddot(m, p + h * k3p, k4p);
    m->v[VR_PHI] = p + h / 6.0 * (k1p + 2.0 * k2p + 2.0 * k3p + k4p);
    m->v[VR_PHI_DOT] = r + h / 6.0 * (k1r + 2.0 * k2r + 2.0 * k3r + k4r);
}

const char *fmi2GetTypesPlatform(void) { return fmi2TypesPlatform; }
const char *fmi2GetVersion(void) { return fmi2Version; }

fmi2Component fmi2Instantiate(fmi2String name, fmi2Type type, fmi2String guid,
                              fmi2String resources, const fmi2CallbackFunctions *cb,
                              fmi2Boolean visible, fmi2Boolean logging) {
    (void)resources; (void)visible; (void)logging;
    if (type != fmi2CoSimulation || strcmp(guid, "{7c3e0f2a-twist-paper}") != 0) {
        if (cb && cb->logger)
            cb->logger(cb->componentEnvironment, name, fmi2Error, "logError",
                       "wrong interface type or GUID");
        return NULL;
    }
    Twist *m = calloc(1, sizeof *m);
    if (!m) return NULL;
    m->cb = cb;
    strncpy(m->name, name ? name : "", sizeof m->name - 1);
    m->v[VR_L] = 20.0;
    m->v[VR_M] = 40000.0;
    m->v[VR_G] = 9.81;
    m->v[VR_A] = 12.0;
    m->v[VR_B] = 2.438;
    m->v[VR_KL] = 0.01;
    m->v[VR_KC] = 0.01;
    m->v[VR_H] = 0.001;
    m->v[VR_FAIL] = -1.0;
    m->v[VR_NAN] = -1.0;
    m->v[VR_CRASH] = -1.0;
    return m;
}

void fmi2FreeInstance(fmi2Component c) { free(c); }

fmi2Status fmi2SetDebugLogging(fmi2Component c, fmi2Boolean on, size_t n, const fmi2String cats[]) {
    (void)c; (void)on; (void)n; (void)cats;
    return fmi2OK;
}

fmi2Status fmi2SetupExperiment(fmi2Component c, fmi2Boolean tolDef, fmi2Real tol,
                               fmi2Real start, fmi2Boolean stopDef, fmi2Real stop) {
    (void)tolDef; (void)tol; (void)stopDef; (void)stop;
    ((Twist *)c)->time = start;
    return fmi2OK;
}

fmi2Status fmi2EnterInitializationMode(fmi2Component c) { (void)c; return fmi2OK; }

fmi2Status fmi2ExitInitializationMode(fmi2Component c) {
    Twist *m = c;
    m->v[VR_PHI] = m->v[VR_PHI0];
    m->v[VR_PHI_DOT] = m->v[VR_PHI_DOT0];
    return fmi2OK;
}

fmi2Status fmi2Terminate(fmi2Component c) { (void)c; return fmi2OK; }
fmi2Status fmi2Reset(fmi2Component c) { (void)c; return fmi2Error; }

fmi2Status fmi2GetReal(fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2Real v[]) {
    Twist *m = c;
    for (size_t i = 0; i < n; i++) {
        if (vr[i] >= VR_COUNT) return fmi2Error;
        v[i] = m->v[vr[i]];
    }
    return fmi2OK;
}

fmi2Status fmi2SetReal(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Real v[]) {
    Twist *m = c;
    for (size_t i = 0; i < n; i++) {
        if (vr[i] >= VR_COUNT || vr[i] == VR_PHI || vr[i] == VR_PHI_DOT) return fmi2Error;
        m->v[vr[i]] = v[i];
    }
    return fmi2OK;
}

fmi2Status fmi2DoStep(fmi2Component c, fmi2Real t, fmi2Real h, fmi2Boolean noPrior) {
    Twist *m = c;
    (void)noPrior;
    if (m->v[VR_FAIL] >= 0.0 && t >= m->v[VR_FAIL]) {
        if (m->cb && m->cb->logger)
            m->cb->logger(m->cb->componentEnvironment, m->name, fmi2Error, "logStatusError",
                          "fail_after_s reached: refusing the step");
        return fmi2Error;
    }
    if (m->v[VR_CRASH] >= 0.0 && t >= m->v[VR_CRASH]) raise(SIGSEGV);
    if (!(m->v[VR_L] > 0.0)) return fmi2Error;
    const int n = (int)ceil(h / m->v[VR_H] - 1e-9);
    for (int i = 0; i < n; i++) rk4(m, h / n);
    if (m->v[VR_NAN] >= 0.0 && t + h > m->v[VR_NAN]) m->v[VR_PHI] = NAN;
    m->time = t + h;
    return fmi2OK;
}

/* What a co-simulation FMU must export but this one does not support. */
fmi2Status fmi2GetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2Integer v[]) { (void)c; (void)vr; (void)n; (void)v; return fmi2Error; }
fmi2Status fmi2GetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2Boolean v[]) { (void)c; (void)vr; (void)n; (void)v; return fmi2Error; }
fmi2Status fmi2GetString(fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2String v[]) { (void)c; (void)vr; (void)n; (void)v; return fmi2Error; }
fmi2Status fmi2SetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Integer v[]) { (void)c; (void)vr; (void)n; (void)v; return fmi2Error; }
fmi2Status fmi2SetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Boolean v[]) { (void)c; (void)vr; (void)n; (void)v; return fmi2Error; }
fmi2Status fmi2SetString(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2String v[]) { (void)c; (void)vr; (void)n; (void)v; return fmi2Error; }
fmi2Status fmi2GetFMUstate(fmi2Component c, fmi2FMUstate *s) { (void)c; (void)s; return fmi2Error; }
fmi2Status fmi2SetFMUstate(fmi2Component c, fmi2FMUstate s) { (void)c; (void)s; return fmi2Error; }
fmi2Status fmi2FreeFMUstate(fmi2Component c, fmi2FMUstate *s) { (void)c; (void)s; return fmi2Error; }
fmi2Status fmi2SerializedFMUstateSize(fmi2Component c, fmi2FMUstate s, size_t *n) { (void)c; (void)s; (void)n; return fmi2Error; }
fmi2Status fmi2SerializeFMUstate(fmi2Component c, fmi2FMUstate s, fmi2Byte b[], size_t n) { (void)c; (void)s; (void)b; (void)n; return fmi2Error; }
fmi2Status fmi2DeSerializeFMUstate(fmi2Component c, const fmi2Byte b[], size_t n, fmi2FMUstate *s) { (void)c; (void)b; (void)n; (void)s; return fmi2Error; }
fmi2Status fmi2GetDirectionalDerivative(fmi2Component c, const fmi2ValueReference u[], size_t nu, const fmi2ValueReference z[], size_t nz, const fmi2Real dv[], fmi2Real dz[]) { (void)c; (void)u; (void)nu; (void)z; (void)nz; (void)dv; (void)dz; return fmi2Error; }
fmi2Status fmi2SetRealInputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Integer o[], const fmi2Real v[]) { (void)c; (void)vr; (void)n; (void)o; (void)v; return fmi2Error; }
fmi2Status fmi2GetRealOutputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Integer o[], fmi2Real v[]) { (void)c; (void)vr; (void)n; (void)o; (void)v; return fmi2Error; }
fmi2Status fmi2DoStep(fmi2Component c, fmi2Real t, fmi2Real h, fmi2Boolean noPrior);
fmi2Status fmi2CancelStep(fmi2Component c) { (void)c; return fmi2Error; }
fmi2Status fmi2GetStatus(fmi2Component c, const fmi2StatusKind k, fmi2Status *v) { (void)c; (void)k; (void)v; return fmi2Error; }
fmi2Status fmi2GetRealStatus(fmi2Component c, const fmi2StatusKind k, fmi2Real *v) { (void)c; (void)k; (void)v; return fmi2Error; }
fmi2Status fmi2GetIntegerStatus(fmi2Component c, const fmi2StatusKind k, fmi2Integer *v) { (void)c; (void)k; (void)v; return fmi2Error; }
fmi2Status fmi2GetBooleanStatus(fmi2Component c, const fmi2StatusKind k, fmi2Boolean *v) { (void)c; (void)k; (void)v; return fmi2Error; }
fmi2Status fmi2GetStringStatus(fmi2Component c, const fmi2StatusKind k, fmi2String *v) { (void)c; (void)k; (void)v; return fmi2Error; }
