/* Smallest accepted det R. The filters divide the cofactors of S = P + R by det S >= det R (P is
 * positive semi-definite); with det R >= this bound det S is a normal float (FLT_MIN = 1.2e-38) with
 * eight decades to spare for rounding, so S^-1 stays finite. */
#define SMCIMM_MIN_DET_R ${min_det_r}
