/* One corrupted-state scenario of the SMC-IMM firmware API, for a property test over the compiled library
 * (tests/codegen/emit/test_fuzz.py, through ctypes): the default tuning, `before` steps of a small
 * trajectory, one field of the state set to `value`, `after` more steps. -DSMCIMM_FUZZ_SINGLE selects
 * the float API. Writes, for each step after the corruption: status, out.filter_reset, u, xhat[3]
 * (6 doubles a step into `log`). Returns 0, or -1 if the init failed or a field is unknown. */
#include <math.h>

#ifdef SMCIMM_FUZZ_SINGLE
#include "smcimm_embedded_f32.h"
typedef float real;
#define API(name) smcimm_f32_##name
#else
#include "smcimm_embedded.h"
typedef double real;
#define API(name) smcimm_##name
#endif

int corrupt_run(int before, int field, int index, double value, int after, double *log);

static void inputs(int k, real z[3], real xd[3], real xd_next[3]) {
    int i;
    for (i = 0; i < 3; ++i) {
        xd[i] = (real)(1e-2 * sin(1e-2 * k + i));
        xd_next[i] = (real)(1e-2 * sin(1e-2 * (k + 1) + i));
        z[i] = xd[i];
    }
}

int corrupt_run(int before, int field, int index, double value, int after, double *log) {
    API(tuning) t;
    API(imm_state) s;
    API(output) out;
    API(imm_bank) *b;
    real x0[3] = {0, 0, 0};
    real P0[9] = {(real)1e-6, 0, 0, 0, (real)1e-6, 0, 0, 0, (real)1e-6};
    real mu0[SMCIMM_N_MODES] = {1};
    real z[3], xd[3], xd_next[3];
    real v = (real)value;
    unsigned i = (unsigned)index; /* the entry of an array field: index modulo its length */
    int k;
    API(default_tuning)(&t);
    if (API(imm_init)(&s, &t, x0, P0, mu0) != SMCIMM_OK) return -1;
    for (k = 0; k < before; ++k) {
        inputs(k, z, xd, xd_next);
        (void)API(imm_step)(&s, z, xd, xd_next, &out);
    }
    b = &s.bank[s.current];
    switch (field) {
    case 0: b->mu[i % SMCIMM_N_MODES] = v; break;
    case 1: (&b->x[0][0])[i % (3u * SMCIMM_N_MODES)] = v; break;
    case 2: (&b->P[0][0][0])[i % (9u * SMCIMM_N_MODES)] = v; break;
    case 3: b->y_hold[i % 3u] = v; break;
    case 4: b->u_prev = v; break;
    case 5: s.current = index; break;
    case 6: s.started = index; break;
    default: return -1;
    }
    for (k = 0; k < after; ++k) {
        inputs(before + k, z, xd, xd_next);
        log[6 * k] = API(imm_step)(&s, z, xd, xd_next, &out);
        log[6 * k + 1] = out.filter_reset;
        log[6 * k + 2] = out.u;
        log[6 * k + 3] = out.xhat[0];
        log[6 * k + 4] = out.xhat[1];
        log[6 * k + 5] = out.xhat[2];
    }
    return 0;
}
