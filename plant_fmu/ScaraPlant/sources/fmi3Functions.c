/* FMI 3.0 co-simulation glue for ScaraPlant: instance life cycle, call-order checks,
 * variable access, FMU state and doStep. The physics is in model.c.
 * Every FMI 3 function is exported; those this FMU does not support return fmi3Error.
 */
#include <math.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "fmi3Functions.h"
#include "model.h"

typedef enum { StartAndEnd, Instantiated, InitializationMode, StepMode, Terminated } Mode;

static const char *MODE_NAMES[] = {"StartAndEnd", "Instantiated", "InitializationMode", "StepMode", "Terminated"};

typedef struct {
    Mode mode;
    char *name;
    fmi3InstanceEnvironment env;
    fmi3LogMessageCallback log;
    bool logging_on;
    ModelData d;
} Instance;

/* A saved FMU state: a byte copy, tagged so that foreign buffers are refused. */
#define STATE_MAGIC 0x5343415250554D31ULL /* "SCARPUM1" */
typedef struct {
    uint64_t magic;
    Mode mode;
    ModelData d;
} SavedState;

static void logf_(Instance *s, fmi3Status status, const char *category, const char *fmt, ...) {
    if (!s || !s->log) return;
    if (status == fmi3OK && !s->logging_on) return;
    char buf[512];
    va_list ap;
    va_start(ap, fmt);
    vsnprintf(buf, sizeof buf, fmt, ap);
    va_end(ap);
    s->log(s->env, status, category, buf);
}

#define ERR(s, ...) (logf_((s), fmi3Error, "logStatusError", __VA_ARGS__), fmi3Error)

/* Check the instance pointer and that the current mode is one of the allowed (bit mask). */
#define MASK(m) (1u << (m))
static bool allowed(Instance *s, const char *fn, unsigned mask) {
    if (!s) return false;
    if (mask & MASK(s->mode)) return true;
    logf_(s, fmi3Error, "logStatusError", "%s must not be called in %s", fn, MODE_NAMES[s->mode]);
    return false;
}

#define ANY_MODE (MASK(Instantiated) | MASK(InitializationMode) | MASK(StepMode) | MASK(Terminated))
#define SETUP_MODES (MASK(Instantiated) | MASK(InitializationMode))
#define INPUT_MODES (MASK(Instantiated) | MASK(InitializationMode) | MASK(StepMode))

/* ------------------------------------------------------------------ version, logging, life cycle */

const char *fmi3GetVersion(void) { return fmi3Version; }

fmi3Status fmi3SetDebugLogging(fmi3Instance instance, fmi3Boolean loggingOn, size_t nCategories,
                               const fmi3String categories[]) {
    (void)nCategories;
    (void)categories;
    Instance *s = (Instance *)instance;
    if (!allowed(s, "fmi3SetDebugLogging", ANY_MODE)) return fmi3Error;
    s->logging_on = loggingOn;
    return fmi3OK;
}

fmi3Instance fmi3InstantiateModelExchange(fmi3String instanceName, fmi3String instantiationToken,
                                          fmi3String resourcePath, fmi3Boolean visible, fmi3Boolean loggingOn,
                                          fmi3InstanceEnvironment instanceEnvironment,
                                          fmi3LogMessageCallback logMessage) {
    (void)instanceName, (void)instantiationToken, (void)resourcePath, (void)visible, (void)loggingOn;
    if (logMessage) logMessage(instanceEnvironment, fmi3Error, "logStatusError", "ScaraPlant supports co-simulation only");
    return NULL;
}

fmi3Instance fmi3InstantiateCoSimulation(fmi3String instanceName, fmi3String instantiationToken,
                                         fmi3String resourcePath, fmi3Boolean visible, fmi3Boolean loggingOn,
                                         fmi3Boolean eventModeUsed, fmi3Boolean earlyReturnAllowed,
                                         const fmi3ValueReference requiredIntermediateVariables[],
                                         size_t nRequiredIntermediateVariables,
                                         fmi3InstanceEnvironment instanceEnvironment,
                                         fmi3LogMessageCallback logMessage,
                                         fmi3IntermediateUpdateCallback intermediateUpdate) {
    (void)resourcePath, (void)visible, (void)earlyReturnAllowed, (void)requiredIntermediateVariables;
    (void)nRequiredIntermediateVariables, (void)intermediateUpdate;
    if (!instantiationToken || strcmp(instantiationToken, INSTANTIATION_TOKEN) != 0) {
        if (logMessage) logMessage(instanceEnvironment, fmi3Error, "logStatusError", "wrong instantiationToken");
        return NULL;
    }
    if (eventModeUsed) {
        if (logMessage) logMessage(instanceEnvironment, fmi3Error, "logStatusError", "event mode is not supported");
        return NULL;
    }
    Instance *s = (Instance *)calloc(1, sizeof(Instance));
    if (!s) return NULL;
    const char *name = instanceName ? instanceName : "ScaraPlant";
    s->name = (char *)malloc(strlen(name) + 1);
    if (!s->name) {
        free(s);
        return NULL;
    }
    strcpy(s->name, name);
    s->env = instanceEnvironment;
    s->log = logMessage;
    s->logging_on = loggingOn;
    s->mode = Instantiated;
    model_set_defaults(&s->d);
    return s;
}

fmi3Instance fmi3InstantiateScheduledExecution(fmi3String instanceName, fmi3String instantiationToken,
                                               fmi3String resourcePath, fmi3Boolean visible, fmi3Boolean loggingOn,
                                               fmi3InstanceEnvironment instanceEnvironment,
                                               fmi3LogMessageCallback logMessage, fmi3ClockUpdateCallback clockUpdate,
                                               fmi3LockPreemptionCallback lockPreemption,
                                               fmi3UnlockPreemptionCallback unlockPreemption) {
    (void)instanceName, (void)instantiationToken, (void)resourcePath, (void)visible, (void)loggingOn;
    (void)clockUpdate, (void)lockPreemption, (void)unlockPreemption;
    if (logMessage) logMessage(instanceEnvironment, fmi3Error, "logStatusError", "ScaraPlant supports co-simulation only");
    return NULL;
}

void fmi3FreeInstance(fmi3Instance instance) {
    Instance *s = (Instance *)instance;
    if (!s) return;
    free(s->name);
    free(s);
}

fmi3Status fmi3EnterInitializationMode(fmi3Instance instance, fmi3Boolean toleranceDefined, fmi3Float64 tolerance,
                                       fmi3Float64 startTime, fmi3Boolean stopTimeDefined, fmi3Float64 stopTime) {
    (void)toleranceDefined, (void)tolerance, (void)stopTimeDefined, (void)stopTime;
    Instance *s = (Instance *)instance;
    if (!allowed(s, "fmi3EnterInitializationMode", MASK(Instantiated))) return fmi3Error;
    if (!isfinite(startTime)) return ERR(s, "startTime must be finite");
    s->d.r[vr_time] = startTime;
    s->mode = InitializationMode;
    return fmi3OK;
}

fmi3Status fmi3ExitInitializationMode(fmi3Instance instance) {
    Instance *s = (Instance *)instance;
    if (!allowed(s, "fmi3ExitInitializationMode", MASK(InitializationMode))) return fmi3Error;
    char msg[256];
    if (!model_validate(&s->d, msg, sizeof msg)) return ERR(s, "%s", msg);
    model_initialize(&s->d);
    s->mode = StepMode;
    return fmi3OK;
}

fmi3Status fmi3EnterEventMode(fmi3Instance instance) { return ERR((Instance *)instance, "event mode is not supported"); }

fmi3Status fmi3Terminate(fmi3Instance instance) {
    Instance *s = (Instance *)instance;
    if (!allowed(s, "fmi3Terminate", MASK(StepMode) | MASK(InitializationMode))) return fmi3Error;
    s->mode = Terminated;
    return fmi3OK;
}

fmi3Status fmi3Reset(fmi3Instance instance) {
    Instance *s = (Instance *)instance;
    if (!allowed(s, "fmi3Reset", ANY_MODE)) return fmi3Error;
    model_set_defaults(&s->d);
    s->mode = Instantiated;
    return fmi3OK;
}

/* ------------------------------------------------------------------ getters */

#define CHECK_N(fn)                                                                          \
    if (nValues != nValueReferences)                                                         \
        return ERR(s, "%s: nValues (%zu) != nValueReferences (%zu)", fn, nValues, nValueReferences)

fmi3Status fmi3GetFloat64(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences,
                          fmi3Float64 values[], size_t nValues) {
    Instance *s = (Instance *)instance;
    if (!allowed(s, "fmi3GetFloat64", ANY_MODE)) return fmi3Error;
    CHECK_N("fmi3GetFloat64");
    for (size_t i = 0; i < nValueReferences; i++) {
        const fmi3ValueReference vr = valueReferences[i];
        if (vr >= N_FLOAT64) return ERR(s, "fmi3GetFloat64: unknown value reference %u", vr);
        values[i] = s->d.r[vr];
    }
    return fmi3OK;
}

fmi3Status fmi3GetBoolean(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences,
                          fmi3Boolean values[], size_t nValues) {
    Instance *s = (Instance *)instance;
    if (!allowed(s, "fmi3GetBoolean", ANY_MODE)) return fmi3Error;
    CHECK_N("fmi3GetBoolean");
    for (size_t i = 0; i < nValueReferences; i++) {
        const fmi3ValueReference vr = valueReferences[i];
        if (vr < BOOL_BASE || vr >= BOOL_BASE + N_BOOLEAN)
            return ERR(s, "fmi3GetBoolean: unknown value reference %u", vr);
        values[i] = s->d.b[vr - BOOL_BASE];
    }
    return fmi3OK;
}

fmi3Status fmi3GetInt32(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences,
                        fmi3Int32 values[], size_t nValues) {
    Instance *s = (Instance *)instance;
    if (!allowed(s, "fmi3GetInt32", ANY_MODE)) return fmi3Error;
    CHECK_N("fmi3GetInt32");
    for (size_t i = 0; i < nValueReferences; i++) {
        const fmi3ValueReference vr = valueReferences[i];
        if (vr < INT32_BASE || vr >= INT32_BASE + N_INT32)
            return ERR(s, "fmi3GetInt32: unknown value reference %u", vr);
        values[i] = s->d.encoder_counts[vr - INT32_BASE];
    }
    return fmi3OK;
}

fmi3Status fmi3GetUInt64(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences,
                         fmi3UInt64 values[], size_t nValues) {
    Instance *s = (Instance *)instance;
    if (!allowed(s, "fmi3GetUInt64", ANY_MODE)) return fmi3Error;
    CHECK_N("fmi3GetUInt64");
    for (size_t i = 0; i < nValueReferences; i++) {
        if (valueReferences[i] != VR_SEED)
            return ERR(s, "fmi3GetUInt64: unknown value reference %u", valueReferences[i]);
        values[i] = s->d.seed;
    }
    return fmi3OK;
}

fmi3Status fmi3GetInt64(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences,
                        fmi3Int64 values[], size_t nValues) {
    Instance *s = (Instance *)instance;
    if (!allowed(s, "fmi3GetInt64", ANY_MODE)) return fmi3Error;
    CHECK_N("fmi3GetInt64");
    for (size_t i = 0; i < nValueReferences; i++) {
        if (valueReferences[i] != VR_SOLVER_STEPS)
            return ERR(s, "fmi3GetInt64: unknown value reference %u", valueReferences[i]);
        values[i] = s->d.solver_steps;
    }
    return fmi3OK;
}

/* Types without variables: only empty requests succeed. */
#define NO_VARIABLES(fn)                                                   \
    Instance *s = (Instance *)instance;                                    \
    (void)valueReferences, (void)values;                                   \
    if (!allowed(s, #fn, ANY_MODE)) return fmi3Error;                      \
    if (nValueReferences > 0) return ERR(s, #fn ": unknown value reference %u", valueReferences[0]); \
    return fmi3OK

#define GETTER_STUB(fn, T)                                                                                   \
    fmi3Status fn(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences, \
                  T values[], size_t nValues) {                                                              \
        (void)nValues;                                                                                       \
        NO_VARIABLES(fn);                                                                                    \
    }
#define SETTER_STUB(fn, T)                                                                                   \
    fmi3Status fn(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences, \
                  const T values[], size_t nValues) {                                                        \
        (void)nValues;                                                                                       \
        NO_VARIABLES(fn);                                                                                    \
    }

GETTER_STUB(fmi3GetFloat32, fmi3Float32)
GETTER_STUB(fmi3GetInt8, fmi3Int8)
GETTER_STUB(fmi3GetUInt8, fmi3UInt8)
GETTER_STUB(fmi3GetInt16, fmi3Int16)
GETTER_STUB(fmi3GetUInt16, fmi3UInt16)
GETTER_STUB(fmi3GetUInt32, fmi3UInt32)
GETTER_STUB(fmi3GetString, fmi3String)
SETTER_STUB(fmi3SetFloat32, fmi3Float32)
SETTER_STUB(fmi3SetInt8, fmi3Int8)
SETTER_STUB(fmi3SetUInt8, fmi3UInt8)
SETTER_STUB(fmi3SetInt16, fmi3Int16)
SETTER_STUB(fmi3SetUInt16, fmi3UInt16)
SETTER_STUB(fmi3SetUInt32, fmi3UInt32)
SETTER_STUB(fmi3SetString, fmi3String)

fmi3Status fmi3GetBinary(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences,
                         size_t valueSizes[], fmi3Binary values[], size_t nValues) {
    (void)valueSizes, (void)nValues;
    NO_VARIABLES(fmi3GetBinary);
}

fmi3Status fmi3SetBinary(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences,
                         const size_t valueSizes[], const fmi3Binary values[], size_t nValues) {
    (void)valueSizes, (void)nValues;
    NO_VARIABLES(fmi3SetBinary);
}

fmi3Status fmi3GetClock(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences,
                        fmi3Clock values[]) {
    NO_VARIABLES(fmi3GetClock);
}

fmi3Status fmi3SetClock(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences,
                        const fmi3Clock values[]) {
    NO_VARIABLES(fmi3SetClock);
}

/* ------------------------------------------------------------------ setters */

fmi3Status fmi3SetFloat64(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences,
                          const fmi3Float64 values[], size_t nValues) {
    Instance *s = (Instance *)instance;
    if (!allowed(s, "fmi3SetFloat64", INPUT_MODES)) return fmi3Error;
    CHECK_N("fmi3SetFloat64");
    for (size_t i = 0; i < nValueReferences; i++) {
        const fmi3ValueReference vr = valueReferences[i];
        if (vr >= N_FLOAT64) return ERR(s, "fmi3SetFloat64: unknown value reference %u", vr);
        const VarKind kind = model_float64_kind(vr);
        if (kind == KIND_PARAMETER && s->mode == StepMode)
            return ERR(s, "%s is a fixed parameter: set it before initialization ends", model_float64_name(vr));
        if (kind != KIND_PARAMETER && kind != KIND_INPUT) return ERR(s, "%s cannot be set", model_float64_name(vr));
        const char *why = model_check_float64(vr, values[i]);
        if (why) return ERR(s, "%s = %g is refused: %s", model_float64_name(vr), values[i], why);
        s->d.r[vr] = values[i];
    }
    return fmi3OK;
}

fmi3Status fmi3SetBoolean(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences,
                          const fmi3Boolean values[], size_t nValues) {
    Instance *s = (Instance *)instance;
    if (!allowed(s, "fmi3SetBoolean", INPUT_MODES)) return fmi3Error;
    CHECK_N("fmi3SetBoolean");
    for (size_t i = 0; i < nValueReferences; i++) {
        const fmi3ValueReference vr = valueReferences[i];
        if (vr < BOOL_BASE || vr >= BOOL_BASE + FIRST_BOOL_OUTPUT)
            return ERR(s, "fmi3SetBoolean: value reference %u is not an input", vr);
        s->d.b[vr - BOOL_BASE] = values[i];
    }
    return fmi3OK;
}

fmi3Status fmi3SetInt32(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences,
                        const fmi3Int32 values[], size_t nValues) {
    static const char *names[N_INT32] = {"joint1_encoder_counts", "joint2_encoder_counts"};
    Instance *s = (Instance *)instance;
    if (!allowed(s, "fmi3SetInt32", SETUP_MODES)) return fmi3Error;
    CHECK_N("fmi3SetInt32");
    for (size_t i = 0; i < nValueReferences; i++) {
        const fmi3ValueReference vr = valueReferences[i];
        if (vr < INT32_BASE || vr >= INT32_BASE + N_INT32)
            return ERR(s, "fmi3SetInt32: unknown value reference %u", vr);
        const char *why = model_check_int32(vr - INT32_BASE, values[i]);
        if (why) return ERR(s, "%s = %d is refused: %s", names[vr - INT32_BASE], values[i], why);
        s->d.encoder_counts[vr - INT32_BASE] = values[i];
    }
    return fmi3OK;
}

fmi3Status fmi3SetUInt64(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences,
                         const fmi3UInt64 values[], size_t nValues) {
    Instance *s = (Instance *)instance;
    if (!allowed(s, "fmi3SetUInt64", SETUP_MODES)) return fmi3Error;
    CHECK_N("fmi3SetUInt64");
    for (size_t i = 0; i < nValueReferences; i++) {
        if (valueReferences[i] != VR_SEED)
            return ERR(s, "fmi3SetUInt64: unknown value reference %u", valueReferences[i]);
        s->d.seed = values[i];
    }
    return fmi3OK;
}

fmi3Status fmi3SetInt64(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences,
                        const fmi3Int64 values[], size_t nValues) {
    (void)nValues;
    Instance *s = (Instance *)instance;
    (void)values;
    if (!allowed(s, "fmi3SetInt64", INPUT_MODES)) return fmi3Error;
    if (nValueReferences > 0) return ERR(s, "fmi3SetInt64: value reference %u cannot be set", valueReferences[0]);
    return fmi3OK;
}

/* ------------------------------------------------------------------ dependencies and derivatives */

fmi3Status fmi3GetNumberOfVariableDependencies(fmi3Instance instance, fmi3ValueReference valueReference,
                                               size_t *nDependencies) {
    (void)valueReference, (void)nDependencies;
    return ERR((Instance *)instance, "fmi3GetNumberOfVariableDependencies is not supported");
}

fmi3Status fmi3GetVariableDependencies(fmi3Instance instance, fmi3ValueReference dependent,
                                       size_t elementIndicesOfDependent[], fmi3ValueReference independents[],
                                       size_t elementIndicesOfIndependents[], fmi3DependencyKind dependencyKinds[],
                                       size_t nDependencies) {
    (void)dependent, (void)elementIndicesOfDependent, (void)independents, (void)elementIndicesOfIndependents;
    (void)dependencyKinds, (void)nDependencies;
    return ERR((Instance *)instance, "fmi3GetVariableDependencies is not supported");
}

fmi3Status fmi3GetDirectionalDerivative(fmi3Instance instance, const fmi3ValueReference unknowns[], size_t nUnknowns,
                                        const fmi3ValueReference knowns[], size_t nKnowns, const fmi3Float64 seed[],
                                        size_t nSeed, fmi3Float64 sensitivity[], size_t nSensitivity) {
    (void)unknowns, (void)nUnknowns, (void)knowns, (void)nKnowns, (void)seed, (void)nSeed, (void)sensitivity;
    (void)nSensitivity;
    return ERR((Instance *)instance, "fmi3GetDirectionalDerivative is not supported");
}

fmi3Status fmi3GetAdjointDerivative(fmi3Instance instance, const fmi3ValueReference unknowns[], size_t nUnknowns,
                                    const fmi3ValueReference knowns[], size_t nKnowns, const fmi3Float64 seed[],
                                    size_t nSeed, fmi3Float64 sensitivity[], size_t nSensitivity) {
    (void)unknowns, (void)nUnknowns, (void)knowns, (void)nKnowns, (void)seed, (void)nSeed, (void)sensitivity;
    (void)nSensitivity;
    return ERR((Instance *)instance, "fmi3GetAdjointDerivative is not supported");
}

fmi3Status fmi3GetOutputDerivatives(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                                    size_t nValueReferences, const fmi3Int32 orders[], fmi3Float64 values[],
                                    size_t nValues) {
    (void)valueReferences, (void)nValueReferences, (void)orders, (void)values, (void)nValues;
    return ERR((Instance *)instance, "fmi3GetOutputDerivatives is not supported");
}

/* ------------------------------------------------------------------ FMU state */

fmi3Status fmi3GetFMUState(fmi3Instance instance, fmi3FMUState *FMUState) {
    Instance *s = (Instance *)instance;
    if (!allowed(s, "fmi3GetFMUState", ANY_MODE)) return fmi3Error;
    if (!FMUState) return ERR(s, "fmi3GetFMUState: FMUState is NULL");
    SavedState *st = (SavedState *)*FMUState;
    if (!st) {
        st = (SavedState *)malloc(sizeof(SavedState));
        if (!st) return ERR(s, "fmi3GetFMUState: out of memory");
    } else if (st->magic != STATE_MAGIC) {
        return ERR(s, "fmi3GetFMUState: not a ScaraPlant state");
    }
    st->magic = STATE_MAGIC;
    st->mode = s->mode;
    st->d = s->d;
    *FMUState = st;
    return fmi3OK;
}

fmi3Status fmi3SetFMUState(fmi3Instance instance, fmi3FMUState FMUState) {
    Instance *s = (Instance *)instance;
    if (!allowed(s, "fmi3SetFMUState", ANY_MODE)) return fmi3Error;
    const SavedState *st = (const SavedState *)FMUState;
    if (!st || st->magic != STATE_MAGIC) return ERR(s, "fmi3SetFMUState: not a ScaraPlant state");
    s->mode = st->mode;
    s->d = st->d;
    return fmi3OK;
}

fmi3Status fmi3FreeFMUState(fmi3Instance instance, fmi3FMUState *FMUState) {
    Instance *s = (Instance *)instance;
    if (!s) return fmi3Error;
    if (FMUState && *FMUState) {
        free(*FMUState);
        *FMUState = NULL;
    }
    return fmi3OK;
}

fmi3Status fmi3SerializedFMUStateSize(fmi3Instance instance, fmi3FMUState FMUState, size_t *size) {
    (void)FMUState;
    if (!instance) return fmi3Error;
    *size = sizeof(SavedState);
    return fmi3OK;
}

fmi3Status fmi3SerializeFMUState(fmi3Instance instance, fmi3FMUState FMUState, fmi3Byte serializedState[], size_t size) {
    Instance *s = (Instance *)instance;
    if (!s) return fmi3Error;
    const SavedState *st = (const SavedState *)FMUState;
    if (!st || st->magic != STATE_MAGIC) return ERR(s, "fmi3SerializeFMUState: not a ScaraPlant state");
    if (size < sizeof(SavedState)) return ERR(s, "fmi3SerializeFMUState: buffer too small");
    memcpy(serializedState, st, sizeof(SavedState));
    return fmi3OK;
}

fmi3Status fmi3DeserializeFMUState(fmi3Instance instance, const fmi3Byte serializedState[], size_t size,
                                   fmi3FMUState *FMUState) {
    Instance *s = (Instance *)instance;
    if (!s) return fmi3Error;
    SavedState tmp;
    if (size != sizeof(SavedState)) return ERR(s, "fmi3DeserializeFMUState: wrong size %zu", size);
    memcpy(&tmp, serializedState, sizeof tmp);
    if (tmp.magic != STATE_MAGIC) return ERR(s, "fmi3DeserializeFMUState: not a ScaraPlant state");
    SavedState *st = (SavedState *)*FMUState;
    if (!st) {
        st = (SavedState *)malloc(sizeof(SavedState));
        if (!st) return ERR(s, "fmi3DeserializeFMUState: out of memory");
    }
    *st = tmp;
    *FMUState = st;
    return fmi3OK;
}

/* ------------------------------------------------------------------ unsupported: clocks, ME, events */

#define UNSUPPORTED(fn) return ERR((Instance *)instance, #fn " is not supported by ScaraPlant")

fmi3Status fmi3EnterConfigurationMode(fmi3Instance instance) { UNSUPPORTED(fmi3EnterConfigurationMode); }
fmi3Status fmi3ExitConfigurationMode(fmi3Instance instance) { UNSUPPORTED(fmi3ExitConfigurationMode); }

fmi3Status fmi3GetIntervalDecimal(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                                  size_t nValueReferences, fmi3Float64 intervals[], fmi3IntervalQualifier qualifiers[]) {
    (void)valueReferences, (void)nValueReferences, (void)intervals, (void)qualifiers;
    UNSUPPORTED(fmi3GetIntervalDecimal);
}
fmi3Status fmi3GetIntervalFraction(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                                   size_t nValueReferences, fmi3UInt64 counters[], fmi3UInt64 resolutions[],
                                   fmi3IntervalQualifier qualifiers[]) {
    (void)valueReferences, (void)nValueReferences, (void)counters, (void)resolutions, (void)qualifiers;
    UNSUPPORTED(fmi3GetIntervalFraction);
}
fmi3Status fmi3GetShiftDecimal(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                               size_t nValueReferences, fmi3Float64 shifts[]) {
    (void)valueReferences, (void)nValueReferences, (void)shifts;
    UNSUPPORTED(fmi3GetShiftDecimal);
}
fmi3Status fmi3GetShiftFraction(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                                size_t nValueReferences, fmi3UInt64 counters[], fmi3UInt64 resolutions[]) {
    (void)valueReferences, (void)nValueReferences, (void)counters, (void)resolutions;
    UNSUPPORTED(fmi3GetShiftFraction);
}
fmi3Status fmi3SetIntervalDecimal(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                                  size_t nValueReferences, const fmi3Float64 intervals[]) {
    (void)valueReferences, (void)nValueReferences, (void)intervals;
    UNSUPPORTED(fmi3SetIntervalDecimal);
}
fmi3Status fmi3SetIntervalFraction(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                                   size_t nValueReferences, const fmi3UInt64 counters[],
                                   const fmi3UInt64 resolutions[]) {
    (void)valueReferences, (void)nValueReferences, (void)counters, (void)resolutions;
    UNSUPPORTED(fmi3SetIntervalFraction);
}
fmi3Status fmi3SetShiftDecimal(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                               size_t nValueReferences, const fmi3Float64 shifts[]) {
    (void)valueReferences, (void)nValueReferences, (void)shifts;
    UNSUPPORTED(fmi3SetShiftDecimal);
}
fmi3Status fmi3SetShiftFraction(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                                size_t nValueReferences, const fmi3UInt64 counters[], const fmi3UInt64 resolutions[]) {
    (void)valueReferences, (void)nValueReferences, (void)counters, (void)resolutions;
    UNSUPPORTED(fmi3SetShiftFraction);
}
fmi3Status fmi3EvaluateDiscreteStates(fmi3Instance instance) { UNSUPPORTED(fmi3EvaluateDiscreteStates); }
fmi3Status fmi3UpdateDiscreteStates(fmi3Instance instance, fmi3Boolean *discreteStatesNeedUpdate,
                                    fmi3Boolean *terminateSimulation, fmi3Boolean *nominalsOfContinuousStatesChanged,
                                    fmi3Boolean *valuesOfContinuousStatesChanged, fmi3Boolean *nextEventTimeDefined,
                                    fmi3Float64 *nextEventTime) {
    (void)discreteStatesNeedUpdate, (void)terminateSimulation, (void)nominalsOfContinuousStatesChanged;
    (void)valuesOfContinuousStatesChanged, (void)nextEventTimeDefined, (void)nextEventTime;
    UNSUPPORTED(fmi3UpdateDiscreteStates);
}
fmi3Status fmi3EnterContinuousTimeMode(fmi3Instance instance) { UNSUPPORTED(fmi3EnterContinuousTimeMode); }
fmi3Status fmi3CompletedIntegratorStep(fmi3Instance instance, fmi3Boolean noSetFMUStatePriorToCurrentPoint,
                                       fmi3Boolean *enterEventMode, fmi3Boolean *terminateSimulation) {
    (void)noSetFMUStatePriorToCurrentPoint, (void)enterEventMode, (void)terminateSimulation;
    UNSUPPORTED(fmi3CompletedIntegratorStep);
}
fmi3Status fmi3SetTime(fmi3Instance instance, fmi3Float64 time) {
    (void)time;
    UNSUPPORTED(fmi3SetTime);
}
fmi3Status fmi3SetContinuousStates(fmi3Instance instance, const fmi3Float64 continuousStates[],
                                   size_t nContinuousStates) {
    (void)continuousStates, (void)nContinuousStates;
    UNSUPPORTED(fmi3SetContinuousStates);
}
fmi3Status fmi3GetContinuousStateDerivatives(fmi3Instance instance, fmi3Float64 derivatives[],
                                             size_t nContinuousStates) {
    (void)derivatives, (void)nContinuousStates;
    UNSUPPORTED(fmi3GetContinuousStateDerivatives);
}
fmi3Status fmi3GetEventIndicators(fmi3Instance instance, fmi3Float64 eventIndicators[], size_t nEventIndicators) {
    (void)eventIndicators, (void)nEventIndicators;
    UNSUPPORTED(fmi3GetEventIndicators);
}
fmi3Status fmi3GetContinuousStates(fmi3Instance instance, fmi3Float64 continuousStates[], size_t nContinuousStates) {
    (void)continuousStates, (void)nContinuousStates;
    UNSUPPORTED(fmi3GetContinuousStates);
}
fmi3Status fmi3GetNominalsOfContinuousStates(fmi3Instance instance, fmi3Float64 nominals[],
                                             size_t nContinuousStates) {
    (void)nominals, (void)nContinuousStates;
    UNSUPPORTED(fmi3GetNominalsOfContinuousStates);
}
fmi3Status fmi3GetNumberOfEventIndicators(fmi3Instance instance, size_t *nEventIndicators) {
    (void)nEventIndicators;
    UNSUPPORTED(fmi3GetNumberOfEventIndicators);
}
fmi3Status fmi3GetNumberOfContinuousStates(fmi3Instance instance, size_t *nContinuousStates) {
    (void)nContinuousStates;
    UNSUPPORTED(fmi3GetNumberOfContinuousStates);
}
fmi3Status fmi3ActivateModelPartition(fmi3Instance instance, fmi3ValueReference clockReference,
                                      fmi3Float64 activationTime) {
    (void)clockReference, (void)activationTime;
    UNSUPPORTED(fmi3ActivateModelPartition);
}

/* ------------------------------------------------------------------ co-simulation */

fmi3Status fmi3EnterStepMode(fmi3Instance instance) {
    Instance *s = (Instance *)instance;
    if (!allowed(s, "fmi3EnterStepMode", MASK(StepMode))) return fmi3Error;
    return fmi3OK; /* without event mode the FMU is already in Step Mode */
}

fmi3Status fmi3DoStep(fmi3Instance instance, fmi3Float64 currentCommunicationPoint, fmi3Float64 communicationStepSize,
                      fmi3Boolean noSetFMUStatePriorToCurrentPoint, fmi3Boolean *eventHandlingNeeded,
                      fmi3Boolean *terminateSimulation, fmi3Boolean *earlyReturn, fmi3Float64 *lastSuccessfulTime) {
    (void)noSetFMUStatePriorToCurrentPoint;
    Instance *s = (Instance *)instance;
    if (!allowed(s, "fmi3DoStep", MASK(StepMode))) return fmi3Error;
    const double t = s->d.r[vr_time];
    if (eventHandlingNeeded) *eventHandlingNeeded = false;
    if (terminateSimulation) *terminateSimulation = false;
    if (earlyReturn) *earlyReturn = false;
    if (lastSuccessfulTime) *lastSuccessfulTime = t;
    if (!(communicationStepSize > 0.0) || !isfinite(communicationStepSize))
        return ERR(s, "fmi3DoStep: communicationStepSize = %g must be > 0", communicationStepSize);
    if (fabs(currentCommunicationPoint - t) > 1e-9 * fmax(1.0, fabs(t)))
        return ERR(s, "fmi3DoStep: currentCommunicationPoint = %.17g differs from the FMU time %.17g",
                   currentCommunicationPoint, t);
    if (!model_do_step(&s->d, communicationStepSize)) {
        s->mode = Terminated;
        return ERR(s, "fmi3DoStep: the state became non-finite at t = %g", t);
    }
    s->d.r[vr_time] = currentCommunicationPoint + communicationStepSize;
    if (lastSuccessfulTime) *lastSuccessfulTime = s->d.r[vr_time];
    return fmi3OK;
}
