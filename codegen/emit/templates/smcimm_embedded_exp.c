/* exp(x) for x <= 0 and NaN, for the likelihoods: no library call and no branch, the same instructions
 * for every argument (a bounded worst case). With N = ${size}, x = (N m + j) ln2/N + r, |r| <= ln2/(2N):
 * exp(x) = 2^m 2^(j/N) exp(r), 2^(j/N) from a table of the correctly rounded values (as bits),
 * exp(r) - 1 from its Taylor polynomial of degree ${degree} (truncation below ${truncation} relative), 2^m added to
 * the exponent field. The table holds 2^(j/N) 2^${scale}, so that 2^(m + ${scale}) 2^(j/N) is a normal number down
 * to the clamp below, and the result is that times 2^-${scale}: an exact product where the result is normal,
 * the one rounding to the subnormal grid where it is not. x below ${zero_below} is clamped to it by a select (exp(${zero_below}) < 2^-${zero_exponent}, half the
 * smallest subnormal: the result is 0, as correctly rounded exp gives there and at -inf). A NaN passes the
 * clamp and every operation: the result is NaN. Error within ${max_ulp} ulp where the result is normal
 * (x >= ${normal_bound}), measured against the host C library's exp in double and the double exp of the
 * argument in single, and within ${max_subnormal_ulp} ulp of the subnormal grid below (tests/codegen/emit/test_fast_exp.py).
 * x > 0 is outside its domain (correct up to about ${positive_bound}, not beyond): the filters call it with
 * x = -(d_i - min_j d_j)/2, which is <= 0 or NaN for any distances d (fmin ignores a NaN). Define
 * SMCIMM_LIBM_EXP to call the C library's ${libm} instead (the results are then bit for bit those of
 * CasADi's code of the steps, up to the sign of a zero that a selection takes from a -0 input). */
#if defined(SMCIMM_LIBM_EXP)
#define smcimm_exp ${libm}
#else
typedef union { ${real} value; ${uint} bits; } smcimm_exp_word;

/* The bits of 2^(j/N) 2^${scale}, j = 0..N-1 */
static const ${uint} smcimm_exp_table[${size}] = {
    ${table}
};

SMCIMM_INLINE static ${real} smcimm_exp(${real} x) {
    volatile ${real} low = ${zero_below};
    ${real} bound;
    smcimm_exp_word t;
    smcimm_exp_word y;
    ${real} xc;
    ${real} kd;
    ${real} r;
    ${real} q;
    unsigned j;
    /* The clamp, a select (the comparison is false for NaN, which stays). Its bound is read from a
     * volatile local, one store and one load: with a constant bound the compiler branches on the
     * comparison and folds the rest for the constant argument, and the instruction count would
     * depend on x. */
    bound = low;
    xc = (x < bound) ? bound : x;
    /* k = round(x N / ln2): adding the shift constant 1.5 * 2^${shift_exponent} leaves k in the low bits of
     * t (t's bits are the constant's plus k; the constant's low ${zero_bits} bits are 0) */
    t.value = (xc * ${n_over_ln2}) + ${shift};
    kd = t.value - ${shift};
    j = (unsigned)(t.bits & ${mask}u);
    /* r = x - k ln2/N in two parts (ln2/N = hi + lo, k * hi exact) */
    r = (xc - (kd * ${ln2_hi})) - (kd * ${ln2_lo});
    q = r + ((r * r) * (${poly}));
    /* 2^(m + ${scale}) 2^(j/N): (k - j) / N = m added to the exponent field of the table's entry (unsigned:
     * wraps for m < 0; the shift constant's bits are shifted out) */
    y.bits = smcimm_exp_table[j] + ((t.bits - j) << ${exponent_shift});
    return (y.value + (y.value * q)) * ${unscale};
}
#endif
