/* ScaraPlant model interface: the FMI glue (fmi3Functions.c) calls only these. */
#ifndef SCARAPLANT_MODEL_H
#define SCARAPLANT_MODEL_H

#include <stddef.h>

#include "config.h"

typedef enum { KIND_INDEPENDENT, KIND_PARAMETER, KIND_INPUT, KIND_OUTPUT } VarKind;

/* Name and causality of a Float64 value reference (vr < N_FLOAT64). */
const char *model_float64_name(unsigned vr);
VarKind model_float64_kind(unsigned vr);

/* Default (start) values, equal to deploy/robots/fum_scara.yaml. */
void model_set_defaults(ModelData *d);

/* Check one value before it is stored: NULL if acceptable, else what it must be. */
const char *model_check_float64(unsigned vr, double value);
const char *model_check_int32(unsigned idx, int32_t value);

/* Check the parameters together (ordering, start inside the stops). Writes a message
 * naming the parameter into msg and returns false when they are inconsistent. */
bool model_validate(const ModelData *d, char *msg, size_t n);

/* Leave initialization: cache derived constants, set the state from the start values,
 * seed the noise generator and compute the outputs at the start time. */
void model_initialize(ModelData *d);

/* Advance the inputs-held plant by dt [s] with fixed RK4 steps; updates the outputs.
 * Returns false if the state is no longer finite. */
bool model_do_step(ModelData *d, double dt);

#endif
