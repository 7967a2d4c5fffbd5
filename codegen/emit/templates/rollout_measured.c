
/* The measures of a run, accumulated block by block as the closed loop runs (layouts: smcimm.study.metrics_in_c),
 * so that a run needs no pass over its logged arrays afterwards. The audit's law quantities are
 * evaluated in the order smcimm.study.sliding_audit.law_quantities evaluates them, the sums in numpy's orders
 * (sequential per state; pairwise for 1-D means): the measures are the numbers numpy computes from the
 * logged arrays. Maxima ignore NaN: a run with a non-finite x, u or mu has non-finite sums, and its
 * measures are not used (smcimm.study.metrics_in_c.finite). */
#define SMCIMM_A_C 0
#define SMCIMM_A_CFT 3
#define SMCIMM_A_EPSILON 6
#define SMCIMM_A_HOLD_LIMIT 7
#define SMCIMM_A_Y0 8
#define SMCIMM_A_AUDITED 11
#define SMCIMM_M_SQUARES 0
#define SMCIMM_M_MAX_ABS 3
#define SMCIMM_M_DU 6
#define SMCIMM_M_CORRECT 7
#define SMCIMM_M_NEAR_CORRECT 8
#define SMCIMM_M_NORMAL_ERROR 9
#define SMCIMM_M_ENTERED 10
#define SMCIMM_M_MU_SUM 11
#define SMCIMM_M_MODES 12
#define SMCIMM_M_PER_MODE 3

/* numpy's pairwise sum of a[0..n) (its add.reduce of a contiguous 1-D array): eight accumulators per
 * block of <= 128, blocks halved at multiples of 8. */
static double smcimm_pairwise_sum(const double* a, long long n) {
  if (n < 8) {
    double sum = -0.0;
    long long i;
    for (i = 0; i < n; ++i) sum += a[i];
    return sum;
  }
  if (n <= 128) {
    double r[8], sum;
    long long i;
    int j;
    for (j = 0; j < 8; ++j) r[j] = a[j];
    for (i = 8; i < n - (n % 8); i += 8)
      for (j = 0; j < 8; ++j) r[j] += a[i + j];
    sum = ((r[0] + r[1]) + (r[2] + r[3])) + ((r[4] + r[5]) + (r[6] + r[7]));
    for (; i < n; ++i) sum += a[i];
    return sum;
  } else {
    long long half = n / 2;
    half -= half % 8;
    return smcimm_pairwise_sum(a, half) + smcimm_pairwise_sum(a + half, n - half);
  }
}

#if defined(__GNUC__)
#define SMCIMM_NOINLINE __attribute__((noinline))
#else
#define SMCIMM_NOINLINE
#endif

/* The measures of a run while it runs: constants copied from the caller's arrays and the accumulators
 * (a local of the loop, copied into each block's pass, so that no store through a pointer aliases
 * them); written to the caller's measures at the end, the rare reaching steps and peaks directly.
 * gain: per step, the part of gamma_k that does not depend on the measurement
 * (smcimm.study.sliding_audit.trajectory_gain). */
typedef struct {
  double C[3], Ft[3], epsilon, limit;
  const double* gain;
  long long n_switches, window, near_first, near_end;
  const long long* switches;
  double* reach;
  double* peaks;
  double* scratch;
  int audited;
  /* audit: the held measurement, step k-1's s, gamma, K_c, sat and mode; the first step in the layer
   * (-1: none yet); the next switch to come, the first not yet back in the layer */
  double y[3], s, gamma, K_c, sat;
  long long mode_before, entered, next_switch, first_pending;
  /* per true mode: violations |C w_k| > gamma_k, steps in the layer and max |s|/psi after the first entry */
  double modes[SMCIMM_N_PLANT_MODES][SMCIMM_M_PER_MODE];
  /* headline and study: squares, max |e|, correct modes, correct near 3 s; the switches whose peak
   * windows hold the step [active_first, active_end); u_{k-1} */
  double squares[3], max_abs[3], correct, near_correct, u_before, mu_sum;
  long long active_first, active_end;
} smcimm_measure;

static void smcimm_measure_init(const double* audit, const double* gain, const long long* marks, double* measures,
                                double* scratch, smcimm_measure* m) {
  int i, j;
  for (i = 0; i < 3; ++i) {
    m->C[i] = audit[SMCIMM_A_C + i];
    m->Ft[i] = audit[SMCIMM_A_CFT + i];
    m->y[i] = audit[SMCIMM_A_Y0 + i];
    m->squares[i] = 0.0;
    m->max_abs[i] = -HUGE_VAL;
  }
  m->epsilon = audit[SMCIMM_A_EPSILON];
  m->limit = audit[SMCIMM_A_HOLD_LIMIT];
  m->audited = audit[SMCIMM_A_AUDITED] > 0.5;
  m->gain = gain;
  m->n_switches = marks[0]; m->window = marks[1]; m->near_first = marks[2]; m->near_end = marks[3];
  m->switches = marks + 4;
  for (i = 0; i < SMCIMM_N_PLANT_MODES; ++i)
    for (j = 0; j < SMCIMM_M_PER_MODE; ++j) m->modes[i][j] = j == 2 ? -HUGE_VAL : 0.0;
  m->reach = measures + SMCIMM_M_MODES + SMCIMM_M_PER_MODE * SMCIMM_N_PLANT_MODES;
  m->peaks = m->reach + m->n_switches;
  for (i = 0; i < m->n_switches; ++i) {
    m->reach[i] = -1.0;
    for (j = 0; j < 3; ++j) m->peaks[3 * i + j] = -HUGE_VAL;
  }
  m->scratch = scratch;
  m->s = m->gamma = m->K_c = m->sat = 0.0;
  m->mode_before = 0; m->entered = -1; m->next_switch = m->first_pending = 0;
  m->correct = m->near_correct = m->u_before = m->mu_sum = 0.0;
  m->active_first = m->active_end = 0;
}

/* Steps per block: the loop runs a block of steps, then measures it from what the steps logged (into
 * the outputs, or into the loop's block buffers), so that the step's code is the same as unmeasured and
 * the measures' arithmetic runs in loops of its own. */
#define SMCIMM_BLOCK 256

/* The audit's law quantities of steps [k0, k1) (smcimm.study.sliding_audit.law_quantities): the held measurement y
 * of z = x + v, s_k, gamma_k = |e_k| . C F~ + gain_k, psi_k and s_k / psi_k, into the block's arrays. */
static void smcimm_audit_law(smcimm_measure* m, long long k0, long long k1, const double* x, const double* V,
                             const double* xd, double* s, double* gamma, double* psi, double* q) {
  const double C0 = m->C[0], C1 = m->C[1], C2 = m->C[2], F0 = m->Ft[0], F1 = m->Ft[1], F2 = m->Ft[2];
  const double limit = m->limit, epsilon = m->epsilon, *gain = m->gain;
  double y0 = m->y[0], y1 = m->y[1], y2 = m->y[2];
  long long k;
  for (k = k0; k < k1; ++k) {
    const double *xk = x + 3 * (k - k0), *v = V + 3 * k, *d = xd + 3 * k;
    const double z0 = xk[0] + v[0], z1 = xk[1] + v[1], z2 = xk[2] + v[2];
    double e0, e1, e2, g;
    const long long j = k - k0;
    y0 = fabs(z0) <= limit ? z0 : y0;
    y1 = fabs(z1) <= limit ? z1 : y1;
    y2 = fabs(z2) <= limit ? z2 : y2;
    e0 = d[0] - y0; e1 = d[1] - y1; e2 = d[2] - y2;
    s[j] = e0 * C0 + e1 * C1 + e2 * C2;
    g = (fabs(e0) * F0 + fabs(e1) * F1 + fabs(e2) * F2) + gain[k];
    gamma[j] = g;
    psi[j] = g + epsilon;
    q[j] = s[j] / psi[j];
  }
  m->y[0] = y0; m->y[1] = y1; m->y[2] = y2;
}

/* The audit's counts of steps [k0, k1) (smcimm.study.sliding_audit.sliding_audit) from their law quantities: C w_{k-1}
 * = s_{k-1} - K_c,k-1 sat_{k-1} - s_k against gamma_{k-1} in mode[k-1], and after the first step with
 * |s|/psi <= 1, the steps in the layer and the max |s|/psi in mode[k]; each switch's steps until
 * |s_k| <= psi_k. */
static void smcimm_audit_counts(smcimm_measure* m, long long k0, long long k1, const double* s, const double* gamma,
                                const double* psi, const double* q, const long long* mode) {
  /* the modes change rarely: counts of the current modes in registers, added to their blocks on a change */
  long long k, violation_mode = m->mode_before, layer_mode = mode[0];
  double violations = 0.0, in_layer = 0.0, excursion = m->modes[layer_mode][2];
  for (k = k0; k < k1; ++k) {
    const long long j = k - k0;
    const double ratio = fabs(q[j]);   /* = |s| / psi exactly: psi > 0, rounding symmetric in sign */
    if (k > 0) {
      if (m->mode_before != violation_mode) {
        m->modes[violation_mode][0] += violations;
        violations = 0.0;
        violation_mode = m->mode_before;
      }
      violations += fabs(m->s - m->K_c * m->sat - s[j]) > m->gamma;
    }
    if (m->entered < 0 && ratio <= 1.0) m->entered = k;
    if (m->entered >= 0) {
      if (mode[j] != layer_mode) {
        m->modes[layer_mode][1] += in_layer;
        m->modes[layer_mode][2] = excursion;
        in_layer = 0.0;
        layer_mode = mode[j];
        excursion = m->modes[layer_mode][2];
      }
      in_layer += ratio <= 1.0;
      excursion = ratio > excursion ? ratio : excursion;
    }
    while (m->next_switch < m->n_switches && m->switches[m->next_switch] <= k) ++m->next_switch;
    if (m->first_pending < m->next_switch && fabs(s[j]) <= psi[j]) {
      for (; m->first_pending < m->next_switch; ++m->first_pending)
        m->reach[m->first_pending] = (double)(k - m->switches[m->first_pending]);
    }
    m->s = s[j]; m->gamma = gamma[j]; m->K_c = psi[j] + m->epsilon;
    m->sat = q[j] < -1.0 ? -1.0 : q[j] > 1.0 ? 1.0 : q[j];
    m->mode_before = mode[j];
  }
  m->modes[violation_mode][0] += violations;
  m->modes[layer_mode][1] += in_layer;
  m->modes[layer_mode][2] = excursion;
}

/* The headline metrics' and the study's measures of steps [k0, k1) (smcimm.study.metrics, smcimm.study.sweep_metrics)
 * from x, u, mu (null for SMC) of the block, its true modes and the run's x_d. */
static void smcimm_measure_steps(smcimm_measure* m, long long n, long long k0, long long k1, const double* x,
                                 const double* u, const double* mu, const long long* mode, const double* xd) {
  double q0 = m->squares[0], q1 = m->squares[1], q2 = m->squares[2];
  double a0 = m->max_abs[0], a1 = m->max_abs[1], a2 = m->max_abs[2];
  long long k, i;
  for (k = k0; k < k1; ++k) {
    const long long j = k - k0;
    const double *xk = x + 3 * j, *d = xd + 3 * k;
    const double e0 = fabs(d[0] - xk[0]), e1 = fabs(d[1] - xk[1]), e2 = fabs(d[2] - xk[2]);
    q0 += e0 * e0; q1 += e1 * e1; q2 += e2 * e2;
    a0 = e0 > a0 ? e0 : a0; a1 = e1 > a1 ? e1 : a1; a2 = e2 > a2 ? e2 : a2;
    while (m->active_end < m->n_switches && m->switches[m->active_end] <= k) ++m->active_end;
    while (m->active_first < m->active_end && m->switches[m->active_first] + m->window <= k) ++m->active_first;
    for (i = m->active_first; i < m->active_end; ++i) {
      double* peak = m->peaks + 3 * i;
      peak[0] = e0 > peak[0] ? e0 : peak[0];
      peak[1] = e1 > peak[1] ? e1 : peak[1];
      peak[2] = e2 > peak[2] ? e2 : peak[2];
    }
    if (k > 0) m->scratch[k - 1] = (u[j] - m->u_before) * (u[j] - m->u_before);
    m->u_before = u[j];
    if (mu) {
      const double* muk = mu + SMCIMM_N_MODES * j;
      double top = muk[0];
      int best = 0, r;
      for (r = 1; r < SMCIMM_N_MODES; ++r) {   /* numpy's argmax: the first of equal maxima */
        const int higher = muk[r] > top;
        best = higher ? r : best;
        top = higher ? muk[r] : top;
      }
      for (r = 0; r < SMCIMM_N_MODES; ++r) m->mu_sum += muk[r];   /* non-finite if some mu is */
      m->correct += best == mode[j];
      if (k >= m->near_first && k < m->near_end) m->near_correct += best == mode[j];
      m->scratch[n + k] = fabs(muk[0] - (mode[j] == 0 ? 1.0 : 0.0));
    }
  }
  m->squares[0] = q0; m->squares[1] = q1; m->squares[2] = q2;
  m->max_abs[0] = a0; m->max_abs[1] = a1; m->max_abs[2] = a2;
}

/* Measure steps [k0, k1) from x, u, mu (SMC-IMM; null for SMC) of the block, the true modes of the block
 * and the run's xd, V. A local copy of the accumulators, so that no store through a pointer can alias them. */
static SMCIMM_NOINLINE void smcimm_measure_block(smcimm_measure* measure, long long n, long long k0, long long k1,
                                                 const double* x, const double* u, const double* mu,
                                                 const long long* mode, const double* xd, const double* V) {
  smcimm_measure m = *measure;
  double s[SMCIMM_BLOCK], gamma[SMCIMM_BLOCK], psi[SMCIMM_BLOCK], q[SMCIMM_BLOCK];
  smcimm_measure_steps(&m, n, k0, k1, x, u, mu, mode, xd);
  if (m.audited) {
    smcimm_audit_law(&m, k0, k1, x, V, xd, s, gamma, psi, q);
    smcimm_audit_counts(&m, k0, k1, s, gamma, psi, q, mode);
  }
  *measure = m;
}

/* After the last step: the accumulators and the pairwise sums into the caller's measures. */
static void smcimm_measure_end(const smcimm_measure* m, int controller, long long n, double* measures) {
  int i, j;
  for (i = 0; i < 3; ++i) {
    measures[SMCIMM_M_SQUARES + i] = m->squares[i];
    measures[SMCIMM_M_MAX_ABS + i] = m->max_abs[i];
  }
  measures[SMCIMM_M_DU] = n > 1 ? smcimm_pairwise_sum(m->scratch, n - 1) : 0.0;
  measures[SMCIMM_M_CORRECT] = m->correct;
  measures[SMCIMM_M_NEAR_CORRECT] = m->near_correct;
  measures[SMCIMM_M_NORMAL_ERROR] = controller ? smcimm_pairwise_sum(m->scratch + n, n) : 0.0;
  measures[SMCIMM_M_ENTERED] = (double)m->entered;
  measures[SMCIMM_M_MU_SUM] = m->mu_sum;
  for (i = 0; i < SMCIMM_N_PLANT_MODES; ++i)
    for (j = 0; j < SMCIMM_M_PER_MODE; ++j) measures[SMCIMM_M_MODES + SMCIMM_M_PER_MODE * i + j] = m->modes[i][j];
}
