/* The EHA plant step (5.1)-(5.3), x_next = A x + b u - (k0 + k1 x2 x3 + k2 x2^2) sign(x2) e_3, for C
 * that simulates the plant beside a controller (the single-precision closed loop of the simulation).
 * CasADi's C of codegen.design.closed_loop_graph.plant_step_function (model.coefficient_step on
 * symbols), the same statements the double rollouts inline: arg[0] = x[3] [m, m/s, m/s^2],
 * arg[1] = &u [rad/s], arg[2] = one row of the plant coefficient table, laid out as
 * ${coefficients};
 * res[0] = x_next[3]. Double precision: the plant is the simulated physics, not firmware. */
#ifndef SMCIMM_PLANT_H
#define SMCIMM_PLANT_H

#define SMCIMM_PLANT_N_COEFFICIENTS ${n_coefficients}

${helpers}
${kernel}
#endif /* SMCIMM_PLANT_H */
