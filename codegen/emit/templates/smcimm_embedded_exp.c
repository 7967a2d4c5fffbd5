/* exp(x) for x <= 0, for the likelihoods, without a library call in the range the filters use. With
 * N = ${size}, x = (N m + j) ln2/N + r, |r| <= ln2/(2N): exp(x) = 2^m 2^(j/N) exp(r), 2^(j/N) from a table
 * of the correctly rounded values (as bits), exp(r) - 1 from its Taylor polynomial of degree ${degree}
 * (truncation below ${truncation} relative), 2^m added to the exponent field. The fast range
 * -${fast_bound} <= x <= 0 keeps the result a normal number; below it, and for NaN, the C library's
 * ${libm} is called, so that underflow to subnormals and NaN are the library's, except below
 * ${zero_below}, where exp(x) < 2^-${zero_exponent} (half the smallest subnormal) and the result is 0, as the
 * library's. Error within ${max_ulp} ulp over the fast range, measured against the host C library's
 * exp in double and the double exp of the argument in single (tests/codegen/emit/test_fast_exp.py).
 * x > 0 is outside its domain (correct up to ${fast_bound}, not beyond): the filters call it with
 * x = -(d_i - min_j d_j)/2, which is <= 0 or NaN for any distances d (fmin ignores a NaN). Define
 * SMCIMM_LIBM_EXP to call the C library's ${libm} instead (the results are then bit for bit those of
 * CasADi's code of the steps, up to the sign of a zero that a selection takes from a -0 input). */
#if defined(SMCIMM_LIBM_EXP)
#define smcimm_exp ${libm}
#else
typedef union { ${real} value; ${uint} bits; } smcimm_exp_word;

/* The bits of 2^(j/N), j = 0..N-1 */
static const ${uint} smcimm_exp_table[${size}] = {
    ${table}
};

SMCIMM_INLINE static ${real} smcimm_exp(${real} x) {
    smcimm_exp_word t;
    smcimm_exp_word y;
    ${real} kd;
    ${real} r;
    ${real} q;
    unsigned j;
    /* x = 0, the mode of the smallest distance in every step: 1, the value the path below gives */
    if (x == 0.0${f}) return 1.0${f};
    if (!(x >= -${fast_bound})) return (x < ${zero_below}) ? 0.0${f} : ${libm}(x);
    /* k = round(x N / ln2): adding the shift constant 1.5 * 2^${shift_exponent} leaves k in the low bits of
     * t (t's bits are the constant's plus k; the constant's low ${zero_bits} bits are 0) */
    t.value = (x * ${n_over_ln2}) + ${shift};
    kd = t.value - ${shift};
    j = (unsigned)(t.bits & ${mask}u);
    /* r = x - k ln2/N in two parts (ln2/N = hi + lo, k * hi exact) */
    r = (x - (kd * ${ln2_hi})) - (kd * ${ln2_lo});
    q = r + ((r * r) * (${poly}));
    /* 2^m 2^(j/N): (k - j) / N = m added to the exponent field of 2^(j/N) (unsigned: wraps for m < 0;
     * the shift constant's bits are shifted out) */
    y.bits = smcimm_exp_table[j] + ((t.bits - j) << ${exponent_shift});
    return y.value + (y.value * q);
}
#endif
