/* C99 fmax and fmin (7.12.12) as compare and select, so that the target calls no out-of-line library
 * function for them. A NaN argument is ignored (the other is returned; a NaN only if both are, then
 * y), and x and y that compare equal (ties, +0 and -0 among them) give y, as newlib's and glibc's
 * x86-64 fmax and fmin do; C99 leaves the sign of zero of such a tie unspecified (F.9.9.2). The
 * comparison macros are quiet: no floating-point exception for a quiet NaN. */
static casadi_real casadi_fmax(casadi_real x, casadi_real y) {
  return isgreater(x, y) || (isnan(y) && !isnan(x)) ? x : y;
}

static casadi_real casadi_fmin(casadi_real x, casadi_real y) {
  return isless(x, y) || (isnan(y) && !isnan(x)) ? x : y;
}
