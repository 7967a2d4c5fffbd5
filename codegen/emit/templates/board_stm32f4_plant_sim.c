/* The simulated plant behind board_io.h (replace this file on a real board): the linearised EHA
 * x_(k+1) = F_m x_k + G_m u_k, paper (5.4)-(5.9), of eha_matrices.h, in single precision, mode 0
 * (normal) until BOARD_FAULT_TICK and mode 1 (friction) from then on, so that the IMM has a mode
 * change to detect; the measurement is the true state. The matrices are converted to float once,
 * at init, so the per-step cost is 12 float multiply-adds (inside the control interrupt: the
 * "isr" cycles of the report include it, the "step" cycles do not). */
#include "board_io.h"
#include "eha_matrices.h"

#ifndef BOARD_FAULT_TICK
#define BOARD_FAULT_TICK 500U
#endif
/* The mode after the fault: friction, or the only mode of a one-mode model. */
#define BOARD_FAULT_MODE (EHA_N_MODES > 1 ? 1 : 0)

static float plant_F[2][3][3];
static float plant_G[2][3];
static float plant_x[3];

void board_io_init(const float x0[3]) {
    int m, a, b;
    for (m = 0; m < 2; ++m) {
        const int mode = m == 0 ? 0 : BOARD_FAULT_MODE;
        for (a = 0; a < 3; ++a) {
            for (b = 0; b < 3; ++b) plant_F[m][a][b] = (float)EHA_F[mode][a][b];
            plant_G[m][a] = (float)EHA_G[mode][a];
        }
    }
    (void)eha_matrices_all_();
    for (a = 0; a < 3; ++a) plant_x[a] = x0[a];
}

void board_read_measurement(uint32_t k, float z[3]) {
    int a;
    (void)k;
    for (a = 0; a < 3; ++a) z[a] = plant_x[a];
}

void board_write_actuator(uint32_t k, float u) {
    const int m = k < BOARD_FAULT_TICK ? 0 : 1;
    float next[3];
    int a;
    for (a = 0; a < 3; ++a)
        next[a] = plant_F[m][a][0] * plant_x[0] + plant_F[m][a][1] * plant_x[1]
                  + plant_F[m][a][2] * plant_x[2] + plant_G[m][a] * u;
    for (a = 0; a < 3; ++a) plant_x[a] = next[a];
}
