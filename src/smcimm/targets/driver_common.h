/* What the bare-metal drivers (driver.c, soak_driver.c, pil_driver.c) share: the API's names and real
 * type, chosen at build time, and the target driver's desired trajectory.
 *
 * Build-time settings:
 *   DRIVER_API_PREFIX  the API's function prefix (smcimm_ or smcimm_f32_), default smcimm_
 *   DRIVER_REAL        the API's real type (double or float), default double
 * Include it after the API header and, for driver_desired(), after eha_matrices.h. */
#ifndef SMCIMM_DRIVER_COMMON_H
#define SMCIMM_DRIVER_COMMON_H

#ifndef DRIVER_API_PREFIX
#define DRIVER_API_PREFIX smcimm_
#endif
#define DRIVER_CAT2(a, b) a##b
#define DRIVER_CAT(a, b) DRIVER_CAT2(a, b)
#define API(name) DRIVER_CAT(DRIVER_API_PREFIX, name)
#ifndef DRIVER_REAL
#define DRIVER_REAL double
#endif

typedef DRIVER_REAL real;

#ifdef SMCIMM_EHA_MATRICES_H
#define DRIVER_SEGMENT_STEPS 2000L /* one stroke of the desired trajectory */

/* Smooth strokes of 0.02 m (cubic smoothstep) back and forth about 0.0717 m: x_d, its velocity and
 * acceleration at step k. */
static void driver_desired(long k, real xd[3]) {
    long seg = k / DRIVER_SEGMENT_STEPS;
    real tseg = (real)DRIVER_SEGMENT_STEPS * (real)EHA_SAMPLE_TIME;
    real s = (real)(k - seg * DRIVER_SEGMENT_STEPS) / (real)DRIVER_SEGMENT_STEPS;
    real h = (seg % 2 == 0) ? (real)0.02 : (real)-0.02;
    real base = (seg % 2 == 0) ? (real)0.0617 : (real)0.0817;
    xd[0] = base + h * s * s * ((real)3 - (real)2 * s);
    xd[1] = h * (real)6 * s * ((real)1 - s) / tseg;
    xd[2] = h * ((real)6 - (real)12 * s) / (tseg * tseg);
}
#endif

#endif /* SMCIMM_DRIVER_COMMON_H */
