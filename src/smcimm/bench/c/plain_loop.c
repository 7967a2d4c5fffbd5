/* Plain C closed loop of the benchmark (smcimm.bench.runner): the generated closed-loop steps called in a loop,
 * from a private copy of them (SMCIMM_PRIVATE_STEP_HEADER, a quoted file name passed as -D), with the
 * rollout loop's test of z choosing the step. */
#define _POSIX_C_SOURCE 199309L
#include <stdio.h>
#include <stdlib.h>
#include <time.h>
#include SMCIMM_PRIVATE_STEP_HEADER
/* NS, NT, NTAB: lengths of the state, tuning and plant-table inputs, passed as -D by the benchmark.
 * usage: driver IN OUT N REPEATS
 * IN = state[NS], tuning[NT], table[NTAB], xd[3 (N+1)], W[3 N], V[3 N], mode[N] (doubles); OUT = u[N] */
int main(int argc, char **argv) {
  long n, k, i, rep, repeats, sizes[7] = {NS, NT, NTAB, 0, 0, 0, 0};
  double *data[7], best = 1e300, buf[2][NS], *x, *u, *mu, *skipped;
  FILE *f;
  const casadi_real *arg[7]; casadi_real *res[5]; casadi_real w[16]; casadi_int iw[16];
  if (argc != 5) return 2;
  n = atol(argv[3]); repeats = atol(argv[4]);
  sizes[3] = 3 * (n + 1); sizes[4] = sizes[5] = 3 * n; sizes[6] = n;
  f = fopen(argv[1], "rb"); if (!f) return 3;
  for (i = 0; i < 7; ++i) {
    data[i] = malloc(sizeof(double) * sizes[i]);
    if (!data[i] || fread(data[i], sizeof(double), sizes[i], f) != (size_t)sizes[i]) return 4;
  }
  fclose(f);
  x = malloc(sizeof(double) * 3 * n); u = malloc(sizeof(double) * n);
  mu = malloc(sizeof(double) * 3 * n); skipped = malloc(sizeof(double) * n);
  for (rep = 0; rep < repeats; ++rep) {
    struct timespec t0, t1; double dt;
    for (i = 0; i < NS; ++i) buf[0][i] = data[0][i];
    clock_gettime(CLOCK_MONOTONIC, &t0);
    for (k = 0; k < n; ++k) {
      arg[0] = buf[k & 1]; arg[1] = data[3] + 3 * k; arg[2] = data[3] + 3 * (k + 1);
      arg[3] = data[4] + 3 * k; arg[4] = data[5] + 3 * k; arg[5] = data[1];
      arg[6] = data[2] + 15 * (int)data[6][k];
      res[0] = buf[(k + 1) & 1]; res[1] = x + 3 * k; res[2] = u + k; res[3] = mu + 3 * k; res[4] = skipped + k;
      if (k) {
        /* the rollout loop's test of z = x + V (codegen.emit.casadi_c) */
        const double limit = arg[5][SMCIMM_Z_LIMIT], *x0 = arg[0] + SMCIMM_X, *v = arg[4];
        if (fabs(x0[0] + v[0]) <= limit && fabs(x0[1] + v[1]) <= limit && fabs(x0[2] + v[2]) <= limit
            ? smc_imm_cl_step_valid(arg, res, iw, w, 0) : smc_imm_cl_step_held(arg, res, iw, w, 0))
          return 5;
      } else if (smc_imm_cl_first(arg, res, iw, w, 0)) {
        return 5;
      }
    }
    clock_gettime(CLOCK_MONOTONIC, &t1);
    dt = (t1.tv_sec - t0.tv_sec) + 1e-9 * (t1.tv_nsec - t0.tv_nsec);
    if (dt < best) best = dt;
  }
  f = fopen(argv[2], "wb"); if (!f) return 6;
  if (fwrite(u, sizeof(double), n, f) != (size_t)n) return 7;
  fclose(f);
  printf("%.9e\n", best / n);
  return 0;
}
