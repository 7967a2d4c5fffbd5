/* report.h over USART1: TX on PA9 (alternate function 7), 115200 baud, 8 data bits, no parity, one
 * stop bit, polled (RM0090 section 30). USART1 is on APB2, which clock_init sets to HCLK / 2. On QEMU's
 * netduinoplus2, USART1 is the first serial port (`-serial stdio`); QEMU needs neither the clocks
 * nor the pin set up, a board does. */
#include <stdint.h>

#include "registers.h"
#include "report.h"

#define REPORT_BAUD 115200UL
/* Polls of TXE before a character is given up (a character takes 87 us at 115200 baud, about
 * 1,400 polls at 168 MHz): a USART that never becomes ready does not hang the fault handler. */
#define REPORT_POLLS 1000000UL

void report_start(unsigned long hclk_hz) {
    const unsigned long apb2_hz = hclk_hz / 2UL; /* clock_init sets APB2 to HCLK / 2, PLL or not */
    RCC->AHB1ENR |= RCC_AHB1ENR_GPIOAEN;
    RCC->APB2ENR |= RCC_APB2ENR_USART1EN;
    (void)RCC->APB2ENR; /* the clock reaches the peripheral before its first access */
    GPIOA->MODER = (GPIOA->MODER & ~(3UL << (2U * 9U))) | (2UL << (2U * 9U)); /* PA9 alternate */
    GPIOA->AFR[1] = (GPIOA->AFR[1] & ~(0xFUL << 4U)) | (7UL << 4U);           /* AF7: USART1_TX */
    /* Oversampling by 16: BRR = f_APB2 / baud, rounded (mantissa and 4-bit fraction in one). */
    USART1->BRR = (uint32_t)((apb2_hz + REPORT_BAUD / 2UL) / REPORT_BAUD);
    USART1->CR1 = USART_CR1_UE | USART_CR1_TE;
}

void report_write(const char *text) {
    uint32_t polls;
    for (; *text != '\0'; ++text) {
        for (polls = 0U; (USART1->SR & USART_SR_TXE) == 0U && polls < REPORT_POLLS; ++polls) {
        }
        USART1->DR = (uint32_t)(unsigned char)*text;
    }
}

void report_exit(int status) {
    (void)status;
    for (;;) {
        __asm volatile("wfi");
    }
}
