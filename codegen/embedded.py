"""The embedded C API beside CasADi's entry points, the example program, and the generated file set.

``smcimm_embedded.h/.c``: typed state structs, ``*_init`` and ``*_step`` on plain doubles; C99, no heap,
no mutable global state, only ``<math.h>``. The ``.c`` file is one translation unit that includes
CasADi's ``smcimm_step.c`` with its entry points made ``static`` (``CASADI_SYMBOL_EXPORT``) and its
internal symbols renamed (``CODEGEN_PREFIX``): the file exports only the ``smcimm_*`` API, links beside
a separately compiled ``smcimm_step.c`` without clashes, and the compiler inlines the step into the API
function, where the argument arrays are known and CasADi's per-element null-pointer tests on them fold
away (measured -124 instructions per SMC-IMM step, callgrind, gcc -O2). CasADi 3.8.2 has no
CodeGenerator option that drops the unused ``iw``, ``w`` and ``mem`` parameters of its entry points
(``-Wextra`` reports them), and the static entry points this TU does not call are unused, so that
include is wrapped in ``#pragma GCC diagnostic ignored "-Wunused-parameter"`` and
``"-Wunused-function"`` (scoped push/pop); everything else of CasADi's file, and all of ours, compiles
with ``-std=c99 -Wall -Wextra -Wpedantic -Werror``.
"""

from __future__ import annotations

from codegen import cgen
from codegen import controller as ctl
from codegen.emit import banner
from codegen.example import EXAMPLE
from codegen.tuning import c_initialiser, default_tuning

#: Largest accepted z_limit (the numpy reference's ``smcimm.reference.smc.MAX_Z_LIMIT``, not imported:
#: the two implementations are independent; tests/test_robustness.py checks they agree).
MAX_Z_LIMIT = 1e10

__all__ = ["EMBEDDED_HEADER", "EMBEDDED_SOURCE", "EXAMPLE_SOURCE", "embedded_header", "embedded_source",
           "example_source", "generated_files"]

EMBEDDED_HEADER = "smcimm_embedded.h"
EMBEDDED_SOURCE = "smcimm_embedded.c"
EXAMPLE_SOURCE = "example_main.c"

_HEADER = """#ifndef SMCIMM_EMBEDDED_H
#define SMCIMM_EMBEDDED_H
/* Embedded API of the SMC (2.3)-(2.10) and SMC-IMM (3.1)-(3.10), (4.1)-(4.2) controller steps.
 * C99, plain doubles, no heap allocation, no global state; all state lives in the caller's structs.
 * Sample time {T} s; the model matrices of the {r} modes ({modes}) are compiled in. */

#define SMCIMM_N_MODES {r}
#define SMCIMM_N_TUNING {nt}
#define SMCIMM_OK 0
#define SMCIMM_EINVAL 1 /* invalid argument (null pointer, non-finite or out-of-range setting) */
#define SMCIMM_ESTEP 2  /* the generated step reported an error */

typedef struct {{
    double epsilon;                                 /* boundary-layer constant of (2.9)-(2.10), > 0 */
    double u_max;                                   /* input saturation [rad/s], > 0 */
    double v_max[3];                                /* measurement-noise bound of (2.10), >= 0 */
    double mu_floor;                                /* lower bound of every mode probability */
    int use_estimate;                               /* SMC-IMM acts on the IMM estimate (3.9) if 1 */
    double z_limit;                                 /* |z_i| > z_limit is treated as non-finite, */
                                                    /* (0, 1e10]; default 1e6 (issue 5) */
    double transition[SMCIMM_N_MODES][SMCIMM_N_MODES]; /* [i][j] = P(mode j at k+1 | mode i at k) */
    double Q[3][3];                                 /* IMM process-noise covariance (symmetric) */
    double R[3][3];                                 /* IMM measurement-noise covariance (symmetric) */
}} smcimm_tuning;

typedef struct {{
    double tuning[SMCIMM_N_TUNING];                 /* packed by the init function */
    double y_hold[3];                               /* last finite value of each measurement */
}} smcimm_smc_state;

typedef struct {{
    double tuning[SMCIMM_N_TUNING];
    double mu[SMCIMM_N_MODES];                      /* mode probabilities */
    double x[SMCIMM_N_MODES][3];                    /* mode-matched estimates */
    double P[SMCIMM_N_MODES][3][3];                 /* mode-matched covariances (symmetric) */
    double u_prev;                                  /* u_(k-1), input of the next IMM cycle */
    double y_hold[3];
    int started;                                    /* 0 before the first step (no IMM cycle then) */
}} smcimm_imm_state;

typedef struct {{
    double u;                                       /* u_k [rad/s], saturated, never NaN */
    double xhat[3];                                 /* IMM combined estimate (SMC: the held z_k) */
    double mu[SMCIMM_N_MODES];                      /* mu_k used by the law (SMC: mode 0 = 1) */
    int measurement_skipped;                        /* SMC-IMM: the IMM skipped the update of z_k */
}} smcimm_output;                                   /* (non-finite or > z_limit entry; 0 at k = 0); */
                                                    /* SMC: some entry of z_k held */

/* The default tuning: the paper's scenario (model/scenarios/paper.toml, [controller] and [imm]). */
void smcimm_default_tuning(smcimm_tuning *tuning);

int smcimm_smc_init(smcimm_smc_state *state, const smcimm_tuning *tuning, const double x0_est[3]);
/* One standard-SMC step (nominal model). z: measurement (NaN/inf entries are held). */
int smcimm_smc_step(smcimm_smc_state *state, const double z[3], const double xd[3],
                    const double xd_next[3], smcimm_output *out);

/* P0: initial covariance of every mode filter, row-major 3x3; mu0 is normalised to sum 1. */
int smcimm_imm_init(smcimm_imm_state *state, const smcimm_tuning *tuning, const double x0_est[3],
                    const double P0[9], const double mu0[SMCIMM_N_MODES]);
/* One SMC-IMM step k: for k >= 1 the IMM cycle with (u_(k-1), z_k), then the law with mu_k. */
int smcimm_imm_step(smcimm_imm_state *state, const double z[3], const double xd[3],
                    const double xd_next[3], smcimm_output *out);

#endif /* SMCIMM_EMBEDDED_H */
"""

_SOURCE_HEAD = """#include "smcimm_embedded.h"

#include <math.h>

{private_include}
#define SMCIMM_Z_LIMIT_INDEX {z_limit_index} /* position of z_limit in the packed tuning vector */
#define SMCIMM_MAX_Z_LIMIT {max_z_limit}
{default_tuning}

#define SMCIMM_SZ_IW (smc_imm_step_valid_SZ_IW + smc_imm_step_held_SZ_IW + 1)
#define SMCIMM_SZ_W (smc_imm_step_valid_SZ_W + smc_imm_step_held_SZ_W + smc_imm_first_SZ_W + smc_step_SZ_W + 1)
#if defined(__GNUC__)
#define SMCIMM_NOINLINE __attribute__((noinline))
#else
#define SMCIMM_NOINLINE
#endif
"""

_SOURCE_BODY = r"""
void smcimm_default_tuning(smcimm_tuning *t) {
    static const smcimm_tuning defaults = SMCIMM_DEFAULT_TUNING;
    if (!t) return;
    *t = defaults;
}

static int smcimm_finite(double v) { return fabs(v) <= 1.79769313486231570815e+308; }

/* M: row-major 3x3; finite, exactly symmetric, positive diagonal. */
static int smcimm_symmetric(const double *M) {
    int i, j;
    for (i = 0; i < 3; ++i) {
        if (!(M[4 * i] > 0.0)) return 0;
        for (j = 0; j < 3; ++j) if (M[3 * i + j] != M[3 * j + i] || !smcimm_finite(M[3 * i + j])) return 0;
    }
    return 1;
}

/* Validate and pack the tuning in the layout of the generated steps' tuning vector. */
static int smcimm_pack(const smcimm_tuning *t, double v[SMCIMM_N_TUNING]) {
    int i, j, n = 0;
    double row;
    if (!t || !(t->epsilon > 0.0) || !(t->u_max > 0.0) || !smcimm_finite(t->epsilon)
        || !smcimm_finite(t->u_max) || !(t->mu_floor >= 0.0) || !(t->mu_floor * SMCIMM_N_MODES < 1.0)
        || !smcimm_symmetric(&t->Q[0][0]) || !smcimm_symmetric(&t->R[0][0])
        || !(t->z_limit > 0.0) || !(t->z_limit <= SMCIMM_MAX_Z_LIMIT)) return SMCIMM_EINVAL;
    v[n++] = t->epsilon;
    v[n++] = t->u_max;
    for (i = 0; i < 3; ++i) {
        if (!(t->v_max[i] >= 0.0) || !smcimm_finite(t->v_max[i])) return SMCIMM_EINVAL;
        v[n++] = t->v_max[i];
    }
    v[n++] = t->mu_floor;
    v[n++] = t->use_estimate ? 1.0 : 0.0;
    v[n++] = t->z_limit;
    for (i = 0; i < SMCIMM_N_MODES; ++i) {
        row = 0.0;
        for (j = 0; j < SMCIMM_N_MODES; ++j) {
            if (!(t->transition[i][j] >= 0.0)) return SMCIMM_EINVAL;
            row += t->transition[i][j];
            v[n++] = t->transition[i][j];
        }
        if (!(fabs(row - 1.0) <= 1e-9)) return SMCIMM_EINVAL;
    }
    for (i = 0; i < 3; ++i) for (j = 0; j < 3; ++j) v[n++] = t->Q[i][j];
    for (i = 0; i < 3; ++i) for (j = 0; j < 3; ++j) v[n++] = t->R[i][j];
    return SMCIMM_OK;
}

int smcimm_smc_init(smcimm_smc_state *s, const smcimm_tuning *t, const double x0_est[3]) {
    int i;
    if (!s || !x0_est || smcimm_pack(t, s->tuning) != SMCIMM_OK) return SMCIMM_EINVAL;
    for (i = 0; i < 3; ++i) {
        if (!smcimm_finite(x0_est[i])) return SMCIMM_EINVAL;
        s->y_hold[i] = x0_est[i];
    }
    return SMCIMM_OK;
}

int smcimm_smc_step(smcimm_smc_state *s, const double z[3], const double xd[3], const double xd_next[3],
                    smcimm_output *out) {
    casadi_int iw[SMCIMM_SZ_IW];
    casadi_real w[SMCIMM_SZ_W];
    const casadi_real *arg[smc_step_SZ_ARG];
    casadi_real *res[smc_step_SZ_RES];
    double u, y[3];
    int i;
    if (!s || !z || !xd || !xd_next || !out) return SMCIMM_EINVAL;
    arg[0] = z; arg[1] = xd; arg[2] = xd_next; arg[3] = s->y_hold; arg[4] = s->tuning;
    res[0] = &u; res[1] = y;
    if (smc_step(arg, res, iw, w, 0)) return SMCIMM_ESTEP;
    out->u = u;
    out->measurement_skipped = 0;
    for (i = 0; i < 3; ++i) {
        if (!(fabs(z[i]) <= s->tuning[SMCIMM_Z_LIMIT_INDEX])) out->measurement_skipped = 1;  /* NaN too */
        s->y_hold[i] = out->xhat[i] = y[i];
    }
    for (i = 0; i < SMCIMM_N_MODES; ++i) out->mu[i] = i == 0 ? 1.0 : 0.0;
    return SMCIMM_OK;
}

int smcimm_imm_init(smcimm_imm_state *s, const smcimm_tuning *t, const double x0_est[3],
                    const double P0[9], const double mu0[SMCIMM_N_MODES]) {
    int i, a, b;
    double total = 0.0;
    if (!s || !x0_est || !P0 || !mu0 || smcimm_pack(t, s->tuning) != SMCIMM_OK || !smcimm_symmetric(P0))
        return SMCIMM_EINVAL;
    for (i = 0; i < SMCIMM_N_MODES; ++i) {
        if (!(mu0[i] >= 0.0) || !smcimm_finite(mu0[i])) return SMCIMM_EINVAL;
        total += mu0[i];
    }
    if (!(total > 0.0)) return SMCIMM_EINVAL;
    for (a = 0; a < 3; ++a) if (!smcimm_finite(x0_est[a])) return SMCIMM_EINVAL;
    for (i = 0; i < SMCIMM_N_MODES; ++i) {
        s->mu[i] = mu0[i] / total;
        for (a = 0; a < 3; ++a) {
            s->x[i][a] = x0_est[a];
            for (b = 0; b < 3; ++b) s->P[i][a][b] = P0[3 * a + b];
        }
    }
    for (a = 0; a < 3; ++a) s->y_hold[a] = x0_est[a];
    s->u_prev = 0.0;
    s->started = 0;
    return SMCIMM_OK;
}

/* Arguments of the SMC-IMM steps: old IMM state from `from`, new one into `s`. */
static void smcimm_imm_io(const smcimm_imm_state *from, smcimm_imm_state *s, const double z[3],
                          const double xd[3], const double xd_next[3], smcimm_output *out, double *skipped,
                          const casadi_real **arg, casadi_real **res) {
    int i;
    arg[0] = z; arg[1] = xd; arg[2] = xd_next; arg[3] = from->mu; arg[4] = &from->x[0][0];
    arg[5] = &from->P[0][0][0]; arg[6] = &from->u_prev; arg[7] = from->y_hold; arg[8] = from->tuning;
    for (i = 0; i < SMCIMM_N_MODES; ++i) {
        res[2 * i] = s->x[i];
        res[2 * i + 1] = &s->P[i][0][0];
    }
    res[2 * SMCIMM_N_MODES] = s->mu; res[2 * SMCIMM_N_MODES + 1] = out->xhat;
    res[2 * SMCIMM_N_MODES + 2] = &out->u; res[2 * SMCIMM_N_MODES + 3] = s->y_hold;
    res[2 * SMCIMM_N_MODES + 4] = skipped;
}

/* IMM cycle with a held measurement (some z_i non-finite or beyond z_limit): the prediction-only step.
 * It writes some new values before its last read of the old ones, so it reads a copy of the state.
 * Kept out of line: inlined beside the update step it cost that step 35 instructions (callgrind). */
SMCIMM_NOINLINE static int smcimm_imm_held_step(smcimm_imm_state *s, const double z[3], const double xd[3],
                                                const double xd_next[3], smcimm_output *out) {
    casadi_int iw[SMCIMM_SZ_IW];
    casadi_real w[SMCIMM_SZ_W];
    const casadi_real *arg[smc_imm_step_held_SZ_ARG];
    casadi_real *res[smc_imm_step_held_SZ_RES];
    smcimm_imm_state old = *s;
    double skipped;
    smcimm_imm_io(&old, s, z, xd, xd_next, out, &skipped, arg, res);
    if (smc_imm_step_held(arg, res, iw, w, 0)) return SMCIMM_ESTEP;
    out->measurement_skipped = 1;
    return SMCIMM_OK;
}

/* One IMM cycle and the law. The measurement test of the step is made here: a valid z takes the update
 * step, which has no masking of the prediction-only branch, and the held step is taken otherwise; both
 * give exactly the numbers of the generated smc_imm_step (tested). NaN fails the test, and so does inf
 * (z_limit <= SMCIMM_MAX_Z_LIMIT, checked by the init function). The update step updates the IMM state
 * in place: the generator proved (codegen.cgen.check_in_place) that it reads all of mu, x, P and
 * y_hold before it writes any of their new values. */
static int smcimm_imm_cycle_step(smcimm_imm_state *s, const double z[3], const double xd[3],
                                 const double xd_next[3], smcimm_output *out) {
    casadi_int iw[SMCIMM_SZ_IW];
    casadi_real w[SMCIMM_SZ_W];
    const casadi_real *arg[smc_imm_step_valid_SZ_ARG];
    casadi_real *res[smc_imm_step_valid_SZ_RES];
    double skipped, limit = s->tuning[SMCIMM_Z_LIMIT_INDEX];
    if (!(fabs(z[0]) <= limit && fabs(z[1]) <= limit && fabs(z[2]) <= limit))  /* 18 fewer than a loop */
        return smcimm_imm_held_step(s, z, xd, xd_next, out);
    smcimm_imm_io(s, s, z, xd, xd_next, out, &skipped, arg, res);
    if (smc_imm_step_valid(arg, res, iw, w, 0)) return SMCIMM_ESTEP;
    out->measurement_skipped = 0;
    return SMCIMM_OK;
}

int smcimm_imm_step(smcimm_imm_state *s, const double z[3], const double xd[3], const double xd_next[3],
                    smcimm_output *out) {
    casadi_int iw[SMCIMM_SZ_IW];
    casadi_real w[SMCIMM_SZ_W];
    const casadi_real *arg[smc_imm_first_SZ_ARG];
    casadi_real *res[smc_imm_first_SZ_RES];
    int i;
    if (!s || !z || !xd || !xd_next || !out) return SMCIMM_EINVAL;
    if (s->started) {
        if (smcimm_imm_cycle_step(s, z, xd, xd_next, out) != SMCIMM_OK) return SMCIMM_ESTEP;
    } else {
        arg[0] = z; arg[1] = xd; arg[2] = xd_next; arg[3] = s->mu; arg[4] = &s->x[0][0];
        arg[5] = s->y_hold; arg[6] = s->tuning;
        res[0] = &out->u; res[1] = s->y_hold; res[2] = out->xhat;   /* y_hold in place, as above */
        if (smc_imm_first(arg, res, iw, w, 0)) return SMCIMM_ESTEP;
        out->measurement_skipped = 0;
        s->started = 1;
    }
    for (i = 0; i < SMCIMM_N_MODES; ++i) out->mu[i] = s->mu[i];
    s->u_prev = out->u;
    return SMCIMM_OK;
}
"""


def embedded_header(model: ctl.ControllerConstants, sample_time: float) -> str:
    """Text of ``smcimm_embedded.h`` (without banner)."""
    return _HEADER.format(r=model.n_modes, nt=ctl.tuning_size(model.n_modes), T=repr(sample_time),
                          modes=", ".join(model.mode_names))


def default_tuning_define(n_modes: int) -> str:
    """``#define SMCIMM_DEFAULT_TUNING {...}``: the initialiser of ``smcimm_tuning`` (field order) with
    :func:`codegen.tuning.default_tuning`."""
    t = default_tuning(n_modes)
    fields = [t["epsilon"], t["u_max"], t["v_max"], t["mu_floor"], None, t["z_limit"], t["transition"], t["Q"],
              t["R"]]
    values = [str(int(t["use_estimate"])) if v is None else c_initialiser(v) for v in fields]
    return ("/* The default tuning, in the field order of smcimm_tuning (model/scenarios/paper.toml). */\n"
            f"#define SMCIMM_DEFAULT_TUNING {{{', '.join(values)}}}")


def embedded_source(model: ctl.ControllerConstants) -> str:
    """Text of ``smcimm_embedded.c`` (without banner)."""
    return _SOURCE_HEAD.format(private_include=cgen.private_step_include("smcimm_embedded_"),
                               max_z_limit=repr(MAX_Z_LIMIT), default_tuning=default_tuning_define(model.n_modes),
                               z_limit_index=ctl.tuning_layout(model.n_modes)["z_limit"].start) + _SOURCE_BODY


def example_source() -> str:
    """Text of ``example_main.c`` (without banner)."""
    return EXAMPLE


def generated_files(model: ctl.ControllerConstants, source_hash: str, sample_time: float) -> dict[str, bytes]:
    """Every controller file of ``generated/``: name -> exact bytes, each with the DO-NOT-EDIT banner.

    Parameters
    ----------
    model : ControllerConstants
    source_hash : str
    sample_time : float
        T [s] (documentation in the header).

    Returns
    -------
    dict of str -> bytes
    """
    texts = {f"{name}": text for name, text in cgen.casadi_sources(model).items()}
    texts[f"{cgen.ROLLOUT_FILE}.c"] = cgen.rollout_source(model)
    texts[EMBEDDED_HEADER] = embedded_header(model, sample_time)
    texts[EMBEDDED_SOURCE] = embedded_source(model)
    texts[EXAMPLE_SOURCE] = example_source()
    head = banner(source_hash)
    return {name: (head + text).encode("utf-8") for name, text in sorted(texts.items())}
