/* Drives an afmgen FMU's fmi2Functions.c (compiled in, under ASan/UBSan) through its life
 * cycle: instantiate, setup, initialization, steps, outputs, FMU state get/set and
 * (de)serialization, a refused call, reset, a second run, terminate and free. Exits 0 when
 * the second run after fmi2Reset and the run restored from the saved state repeat the
 * first one exactly.
 *
 * Compile with -DFMU_GUID_TEXT="\"{...}\"" -DN_REAL=<reals> -DSTEP=<communication step s>
 * -DN_STEPS=<steps> and the FMU's sources/ on the include path. */
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "fmi2Functions.h"

static int n_messages = 0;

static void logger(fmi2ComponentEnvironment env, fmi2String name, fmi2Status status, fmi2String category,
                   fmi2String message, ...) {
  (void)env;
  ++n_messages;
  printf("log %s %d %s: %s\n", name, (int)status, category, message);
}

#define CHECK(call)                                                      \
  do {                                                                   \
    if ((call) != fmi2OK) {                                              \
      printf("FAILED: %s (line %d)\n", #call, __LINE__);                 \
      return 1;                                                          \
    }                                                                    \
  } while (0)

static int run(fmi2Component c, double* out, fmi2FMUstate* saved) {
  fmi2ValueReference vr[N_REAL];
  int k;
  for (k = 0; k < N_REAL; ++k) vr[k] = (fmi2ValueReference)k;
  CHECK(fmi2SetupExperiment(c, fmi2False, 0.0, 0.0, fmi2False, 0.0));
  CHECK(fmi2EnterInitializationMode(c));
  CHECK(fmi2ExitInitializationMode(c));
  for (k = 0; k < N_STEPS; ++k) {
    if (saved != NULL && k == N_STEPS / 2) CHECK(fmi2GetFMUstate(c, saved));
    if (fmi2DoStep(c, k * STEP, STEP, fmi2True) > fmi2Warning) {
      printf("FAILED: fmi2DoStep at step %d\n", k);
      return 1;
    }
  }
  CHECK(fmi2GetReal(c, vr, N_REAL, out));
  return 0;
}

int main(void) {
  fmi2CallbackFunctions cb = {logger, calloc, free, NULL, NULL};
  fmi2Component c;
  fmi2FMUstate saved = NULL, copy = NULL;
  fmi2ValueReference bad = 100000;
  double first[N_REAL], second[N_REAL], again[N_REAL], r;
  size_t size;
  fmi2Byte* bytes;
  int k;

  printf("%s %s\n", fmi2GetVersion(), fmi2GetTypesPlatform());
  if (fmi2Instantiate("x", fmi2CoSimulation, "{not-this-fmu}", "", &cb, fmi2False, fmi2False) != NULL) return 1;
  c = fmi2Instantiate("harness", fmi2CoSimulation, FMU_GUID_TEXT, "", &cb, fmi2False, fmi2True);
  if (c == NULL) return 1;
  CHECK(fmi2SetDebugLogging(c, fmi2True, 0, NULL));
  if (run(c, first, &saved)) return 1;
  /* refused calls: an unknown value reference, a directional derivative */
  if (fmi2GetReal(c, &bad, 1, &r) != fmi2Error) return 1;
  if (fmi2GetDirectionalDerivative(c, NULL, 0, NULL, 0, NULL, NULL) != fmi2Error) return 1;
  CHECK(fmi2GetRealStatus(c, fmi2LastSuccessfulTime, &r));
  printf("last successful time %.17g\n", r);
  /* serialize the saved state, read it back, and rerun from it */
  CHECK(fmi2SerializedFMUstateSize(c, saved, &size));
  bytes = (fmi2Byte*)malloc(size);
  CHECK(fmi2SerializeFMUstate(c, saved, bytes, size));
  CHECK(fmi2DeSerializeFMUstate(c, bytes, size, &copy));
  free(bytes);
  CHECK(fmi2SetFMUstate(c, copy));
  for (k = N_STEPS / 2; k < N_STEPS; ++k) {
    if (fmi2DoStep(c, k * STEP, STEP, fmi2True) > fmi2Warning) return 1;
  }
  {
    fmi2ValueReference vr[N_REAL];
    for (k = 0; k < N_REAL; ++k) vr[k] = (fmi2ValueReference)k;
    CHECK(fmi2GetReal(c, vr, N_REAL, again));
  }
  CHECK(fmi2FreeFMUstate(c, &saved));
  CHECK(fmi2FreeFMUstate(c, &copy));
  CHECK(fmi2Terminate(c));
  CHECK(fmi2Reset(c));
  if (run(c, second, NULL)) return 1;
  CHECK(fmi2Terminate(c));
  fmi2FreeInstance(c);
  for (k = 0; k < N_REAL; ++k) {
    if (memcmp(&first[k], &second[k], sizeof(double)) != 0 || memcmp(&first[k], &again[k], sizeof(double)) != 0) {
      printf("FAILED: value reference %d differs: %.17g %.17g %.17g\n", k, first[k], second[k], again[k]);
      return 1;
    }
  }
  printf("ok %d messages\n", n_messages);
  return 0;
}
