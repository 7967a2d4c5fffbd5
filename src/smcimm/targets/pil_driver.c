/* Processor-in-the-loop driver: the paper's experiment with the firmware step on the MCU.
 *
 * Both closed loops of the experiment (standard SMC and SMC-IMM, each with its own plant) run in
 * lockstep on the inputs the host drew for the run. Per step k, for each controller: z_k = x_k + v_k
 * in double, rounded to the API's real (a value beyond the float range becomes inf and is held); the
 * firmware step; u_k widened to double (exact); the plant (5.1)-(5.3) advanced in double with the
 * generated step of smcimm_plant.h (the statements the host's double rollouts inline) and one row of
 * the plant coefficient table: x_(k+1) = plant(x_k, u_k) + w_k. This is the loop of the simulation's
 * single-precision backend (smcimm/sim/compiled/c/f32_rollout.c) for either API, so the target's
 * trajectory can be compared with the host's bit for bit. The plant is the simulated physics, not
 * firmware: it stays in double (on an FPU without double, in libgcc's software double, which rounds
 * as IEEE 754 requires).
 *
 * Exchange with the host through semihosting files in QEMU's working directory:
 *   pil_in.bin   header (struct pil_header, then the tuning vector, the plant table, x0, x0_est,
 *                P0 (9), mu0 (r), xd_0 (3), all double), then one struct pil_input per step;
 *   pil_out.bin  one struct pil_output per step.
 * Every block of DRIVER_BLOCK steps is one SYS_READ of its inputs before its steps and one SYS_WRITE
 * of its outputs after them (DRIVER_BLOCK 1: one exchange per step).
 *
 * Build-time settings: DRIVER_API_HEADER, DRIVER_API_PREFIX, DRIVER_REAL as for driver.c;
 * DRIVER_BLOCK (steps per exchange). Each firmware step is bracketed by drv_mark_begin and
 * drv_mark_end (the instruction-counting plugin's markers; two calls of empty functions). stdout:
 * "done" last, or "error <code> <step>". */
#define _POSIX_C_SOURCE 200112L /* open, read, write, close (newlib: semihosting calls) */
#include <fcntl.h>
#include <stdint.h>
#include <stdio.h>
#include <string.h>
#include <unistd.h>

#include "smcimm_plant.h"
#include DRIVER_API_HEADER
#include "driver_common.h"

#ifndef DRIVER_BLOCK
#define DRIVER_BLOCK 1
#endif

#define PIL_MAGIC 0x4c495053u /* "SPIL" little-endian */
#define PIL_MAX_PLANT 8       /* rows of the plant table the driver holds */

struct pil_header {
    uint32_t magic;
    uint32_t steps;
    uint32_t n_modes;    /* must be SMCIMM_N_MODES */
    uint32_t n_tuning;   /* must be SMCIMM_N_TUNING */
    uint32_t n_plant;    /* rows of the plant table, <= PIL_MAX_PLANT */
    uint32_t n_coefficients; /* must be SMCIMM_PLANT_N_COEFFICIENTS */
    uint32_t real_bytes; /* sizeof(real) the host expects */
    uint32_t reserved;
};

struct pil_input {
    double xd_next[3]; /* x_(d,k+1) */
    double v[3];       /* measurement noise v_k */
    double w[3];       /* process noise w_k (scaled), added to x_(k+1) */
    int32_t mode;      /* true plant mode of step k, row of the table */
    int32_t pad;
};

struct pil_output {
    double x_smc[3];     /* plant state x_k of the SMC loop */
    double x_imm[3];     /* plant state x_k of the SMC-IMM loop */
    double u_smc;        /* u_k of SMC, widened */
    double u_imm;        /* u_k of SMC-IMM, widened */
    double mu[SMCIMM_N_MODES]; /* mu_k of SMC-IMM, widened */
    int32_t skipped;     /* SMC-IMM skipped the update of z_k */
    int32_t pad;
};

static double tuning_v[SMCIMM_N_TUNING], table[PIL_MAX_PLANT][SMCIMM_PLANT_N_COEFFICIENTS];
static double x0[3], x0_est[3], P0_d[9], mu0_d[SMCIMM_N_MODES], xd_now[3];
static struct pil_input in_block[DRIVER_BLOCK];
static struct pil_output out_block[DRIVER_BLOCK];

__attribute__((noinline)) void drv_mark_begin(void) { __asm volatile("" ::: "memory"); }
__attribute__((noinline)) void drv_mark_end(void) { __asm volatile("" ::: "memory"); }

static int read_all(int fd, void *buffer, size_t bytes) {
    /* one SYS_READ; newlib's read returns the bytes read */
    return read(fd, buffer, bytes) == (ssize_t)bytes ? 0 : -1;
}

/* The packed tuning vector (the manifest's layout, the API struct's field order) into the API's
 * tuning, rounded to real once. */
static void unpack_tuning(const double *v, API(tuning) *t) {
    int i, j, n = 0;
    t->epsilon = (real)v[n++];
    t->u_max = (real)v[n++];
    for (i = 0; i < 3; ++i) t->v_max[i] = (real)v[n++];
    t->mu_floor = (real)v[n++];
    t->use_estimate = v[n++] > 0.5;
    t->z_limit = (real)v[n++];
    for (i = 0; i < SMCIMM_N_MODES; ++i)
        for (j = 0; j < SMCIMM_N_MODES; ++j) t->transition[i][j] = (real)v[n++];
    for (i = 0; i < 3; ++i)
        for (j = 0; j < 3; ++j) t->Q[i][j] = (real)v[n++];
    for (i = 0; i < 3; ++i)
        for (j = 0; j < 3; ++j) t->R[i][j] = (real)v[n++];
}

/* x <- plant(x, u; row c) + w */
static void plant(double x[3], double u, const double *c, const double w[3]) {
    const double *arg[3];
    double *res[1];
    double next[3];
    int i;
    arg[0] = x;
    arg[1] = &u;
    arg[2] = c;
    res[0] = next;
    smcimm_plant_step(arg, res);
    for (i = 0; i < 3; ++i) x[i] = next[i] + w[i];
}

static int fail(int code, long k) {
    printf("error %d %ld\n", code, k);
    return code;
}

int main(void) {
    struct pil_header h;
    API(tuning) t;
    API(smc_state) smc;
    API(imm_state) imm;
    API(output) out_smc, out_imm;
    double x_smc[3], x_imm[3];
    real est[3], P0[9], mu0[SMCIMM_N_MODES], z[3], d[3], d_next[3];
    long k, done_steps = 0;
    int fd_in, fd_out, i, rc, b, n_block;

    fd_in = open("pil_in.bin", O_RDONLY);
    fd_out = open("pil_out.bin", O_WRONLY | O_CREAT | O_TRUNC, 0644);
    if (fd_in < 0 || fd_out < 0) return fail(3, -1);
    if (read_all(fd_in, &h, sizeof h) || h.magic != PIL_MAGIC || h.n_modes != SMCIMM_N_MODES ||
        h.n_tuning != SMCIMM_N_TUNING || h.n_plant < 1 || h.n_plant > PIL_MAX_PLANT ||
        h.n_coefficients != SMCIMM_PLANT_N_COEFFICIENTS || h.real_bytes != sizeof(real))
        return fail(4, -1);
    if (read_all(fd_in, tuning_v, sizeof tuning_v) ||
        read_all(fd_in, table, h.n_plant * sizeof table[0]) || read_all(fd_in, x0, sizeof x0) ||
        read_all(fd_in, x0_est, sizeof x0_est) || read_all(fd_in, P0_d, sizeof P0_d) ||
        read_all(fd_in, mu0_d, sizeof mu0_d) || read_all(fd_in, xd_now, sizeof xd_now))
        return fail(4, -1);
    unpack_tuning(tuning_v, &t);
    for (i = 0; i < 3; ++i) {
        x_smc[i] = x_imm[i] = x0[i];
        est[i] = (real)x0_est[i];
    }
    for (i = 0; i < 9; ++i) P0[i] = (real)P0_d[i];
    for (i = 0; i < SMCIMM_N_MODES; ++i) mu0[i] = (real)mu0_d[i];
    if (API(smc_init)(&smc, &t, est) != SMCIMM_OK) return fail(5, -1);
    if (API(imm_init)(&imm, &t, est, P0, mu0) != SMCIMM_OK) return fail(5, -1);

    while (done_steps < (long)h.steps) {
        n_block = (long)h.steps - done_steps < DRIVER_BLOCK ? (int)((long)h.steps - done_steps) : DRIVER_BLOCK;
        if (read_all(fd_in, in_block, (size_t)n_block * sizeof in_block[0])) return fail(6, done_steps);
        for (b = 0; b < n_block; ++b) {
            const struct pil_input *in = &in_block[b];
            struct pil_output *o = &out_block[b];
            k = done_steps + b;
            if (in->mode < 0 || in->mode >= (int32_t)h.n_plant) return fail(7, k);
            for (i = 0; i < 3; ++i) {
                d[i] = (real)xd_now[i];
                d_next[i] = (real)in->xd_next[i];
                o->x_smc[i] = x_smc[i];
                o->x_imm[i] = x_imm[i];
            }
            for (i = 0; i < 3; ++i) z[i] = (real)(x_imm[i] + in->v[i]);
            drv_mark_begin();
            rc = API(imm_step)(&imm, z, d, d_next, &out_imm);
            drv_mark_end();
            if (rc != SMCIMM_OK) return fail(8, k);
            for (i = 0; i < 3; ++i) z[i] = (real)(x_smc[i] + in->v[i]);
            drv_mark_begin();
            rc = API(smc_step)(&smc, z, d, d_next, &out_smc);
            drv_mark_end();
            if (rc != SMCIMM_OK) return fail(8, k);
            o->u_imm = (double)out_imm.u;
            o->u_smc = (double)out_smc.u;
            for (i = 0; i < SMCIMM_N_MODES; ++i) o->mu[i] = (double)out_imm.mu[i];
            o->skipped = out_imm.measurement_skipped != 0;
            o->pad = 0;
            plant(x_imm, o->u_imm, table[in->mode], in->w);
            plant(x_smc, o->u_smc, table[in->mode], in->w);
            for (i = 0; i < 3; ++i) xd_now[i] = in->xd_next[i];
        }
        if (write(fd_out, out_block, (size_t)n_block * sizeof out_block[0]) !=
            (ssize_t)((size_t)n_block * sizeof out_block[0]))
            return fail(9, done_steps);
        done_steps += n_block;
    }
    close(fd_out);
    close(fd_in);
    printf("done\n");
    return 0;
}
