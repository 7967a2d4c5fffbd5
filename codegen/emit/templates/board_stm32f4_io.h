#ifndef BOARD_IO_H
#define BOARD_IO_H
/* The board example's two seams with the hardware, called from the SysTick handler once per sample
 * period T = ${sample_time} s:
 *
 *   board_read_measurement(k, z)  at the start of step k: z_k = [position m, velocity m/s,
 *                                 acceleration m/s^2]. Replace with the ADC/encoder read and its
 *                                 scaling; a failed or implausible read is NaN (the controller holds
 *                                 the entry, see smcimm_embedded_f32.h).
 *   board_write_actuator(k, u)    at the end of step k: u_k [rad/s], already saturated to +-u_max,
 *                                 never NaN. Replace with the PWM/DAC write to the pump drive.
 *
 * plant_sim.c implements both with a simulated plant (the generated linear mode models of
 * eha_matrices.h), so that the example runs without hardware: delete it from the build and link a
 * file with the real reads and writes instead. Both run inside the control interrupt, inside the
 * budget of one period: keep them short and non-blocking (start a conversion for the next step, or
 * read a DMA buffer, rather than wait for one). */
#include <stdint.h>

/* Called once before SysTick starts; x0: the state the simulated plant starts in (a real board
 * ignores it). */
void board_io_init(const float x0[3]);
void board_read_measurement(uint32_t k, float z[3]);
void board_write_actuator(uint32_t k, float u);

#endif /* BOARD_IO_H */
