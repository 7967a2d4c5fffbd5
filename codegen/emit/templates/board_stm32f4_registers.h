#ifndef BOARD_REGISTERS_H
#define BOARD_REGISTERS_H
/* The few Cortex-M4 core and STM32F405/407 registers the board example uses, under their CMSIS names
 * (core_cm4.h, stm32f4xx.h), so that code written against this header moves to a vendor's CMSIS
 * headers unchanged. Addresses and bits: ARMv7-M Architecture Reference Manual (ARM DDI 0403E, B3.2
 * System Control Space, C1.6 Debug register support, C1.8 DWT), Cortex-M4 Technical Reference Manual
 * (ARM DDI 0439B), STM32F405/407 reference manual RM0090 (sections 3 flash interface, 7 RCC,
 * 8 GPIO, 30 USART). Only the registers and bits used are defined; a vendor header defines them all. */
#include <stdint.h>

/* SysTick, 0xE000E010 (ARMv7-M B3.3): a 24-bit down-counter that reloads from LOAD and raises the
 * SysTick exception when it wraps from 1 to 0 (so the period is LOAD + 1 clocks). */
typedef struct {
    volatile uint32_t CTRL;        /* 0x00 control and status */
    volatile uint32_t LOAD;        /* 0x04 reload value, 24 bits */
    volatile uint32_t VAL;         /* 0x08 current value; any write clears it and COUNTFLAG */
    volatile const uint32_t CALIB; /* 0x0C calibration */
} SysTick_Type;
#define SysTick ((SysTick_Type *)0xE000E010UL)
#define SysTick_CTRL_ENABLE_Msk (1UL << 0)
#define SysTick_CTRL_TICKINT_Msk (1UL << 1)   /* the wrap raises the SysTick exception */
#define SysTick_CTRL_CLKSOURCE_Msk (1UL << 2) /* 1: the processor clock (HCLK); 0: HCLK/8 on STM32F4 */
#define SysTick_CTRL_COUNTFLAG_Msk (1UL << 16) /* counted to 0 since CTRL was last read; reading clears it */
#define SysTick_LOAD_RELOAD_Msk 0x00FFFFFFUL

/* System control block, 0xE000ED00 (ARMv7-M B3.2.2); the CPACR at offset 0x88 (0xE000ED88). */
typedef struct {
    volatile const uint32_t CPUID; /* 0x00 */
    volatile uint32_t ICSR;        /* 0x04 interrupt control and state */
    volatile uint32_t VTOR;        /* 0x08 */
    volatile uint32_t AIRCR;       /* 0x0C */
    volatile uint32_t SCR;         /* 0x10 */
    volatile uint32_t CCR;         /* 0x14 */
    volatile uint8_t SHP[12];      /* 0x18 system handler priorities, one byte per exception 4..15 */
    volatile uint32_t SHCSR;       /* 0x24 */
    volatile uint32_t CFSR;        /* 0x28 */
    volatile uint32_t HFSR;        /* 0x2C */
    volatile uint32_t DFSR;        /* 0x30 */
    volatile uint32_t MMFAR;       /* 0x34 */
    volatile uint32_t BFAR;        /* 0x38 */
    volatile uint32_t AFSR;        /* 0x3C */
    volatile const uint32_t PFR[2];   /* 0x40 */
    volatile const uint32_t DFR;      /* 0x48 */
    volatile const uint32_t ADR;      /* 0x4C */
    volatile const uint32_t MMFR[4];  /* 0x50 */
    volatile const uint32_t ISAR[5];  /* 0x60 */
    uint32_t RESERVED0[5];            /* 0x74 */
    volatile uint32_t CPACR;          /* 0x88 coprocessor access control */
} SCB_Type;
#define SCB ((SCB_Type *)0xE000ED00UL)
#define SCB_ICSR_PENDSTSET_Msk (1UL << 26) /* SysTick pending: a tick arrived and is not yet taken */
#define SCB_CPACR_CP10_CP11_Msk (0xFUL << 20) /* full access to CP10 and CP11, the FPU */
#define SCB_SHP_SYSTICK 11U                 /* SHP index of SysTick (exception 15) */

/* Debug exception and monitor control, CoreDebug->DEMCR at 0xE000EDFC (ARMv7-M C1.6.5): TRCENA
 * powers the DWT and ITM; without it the DWT registers do not count (and may read 0). */
typedef struct {
    volatile uint32_t DHCSR; /* 0x00 (0xE000EDF0) debug halting control and status */
    volatile uint32_t DCRSR; /* 0x04 */
    volatile uint32_t DCRDR; /* 0x08 */
    volatile uint32_t DEMCR; /* 0x0C (0xE000EDFC) */
} CoreDebug_Type;
#define CoreDebug ((CoreDebug_Type *)0xE000EDF0UL)
#define CoreDebug_DEMCR_TRCENA_Msk (1UL << 24)

/* Data watchpoint and trace unit, 0xE0001000 (ARMv7-M C1.8): CYCCNT counts processor clock cycles
 * (32 bits, wraps every 2^32 / 168 MHz = 25.6 s) when CTRL.CYCCNTENA is set; CTRL.NOCYCCNT reads 1
 * on an implementation without the counter. Cortex-M0/M0+ have no CYCCNT; on a Cortex-M7 the DWT
 * is locked until 0xC5ACCE55 is written to its LAR (0xE0001FB0); the M4 has no such lock. */
typedef struct {
    volatile uint32_t CTRL;   /* 0x00 */
    volatile uint32_t CYCCNT; /* 0x04 cycle count */
} DWT_Type;
#define DWT ((DWT_Type *)0xE0001000UL)
#define DWT_CTRL_CYCCNTENA_Msk (1UL << 0)
#define DWT_CTRL_NOCYCCNT_Msk (1UL << 25)

/* STM32F405/407 reset and clock control, 0x40023800 (RM0090 7.3). */
typedef struct {
    volatile uint32_t CR;      /* 0x00 clock control */
    volatile uint32_t PLLCFGR; /* 0x04 PLL configuration */
    volatile uint32_t CFGR;    /* 0x08 clock configuration */
    uint32_t RESERVED0[9];     /* 0x0C .. 0x2C: interrupts, resets */
    volatile uint32_t AHB1ENR; /* 0x30 AHB1 peripheral clock enable */
    uint32_t RESERVED1[4];     /* 0x34 .. 0x40 */
    volatile uint32_t APB2ENR; /* 0x44 APB2 peripheral clock enable */
} RCC_Type;
#define RCC ((RCC_Type *)0x40023800UL)
#define RCC_CR_PLLON (1UL << 24)
#define RCC_CR_PLLRDY (1UL << 25)
#define RCC_CFGR_SW_PLL 0x2UL              /* SW[1:0]: system clock = PLL */
#define RCC_CFGR_SWS_Msk (0x3UL << 2)
#define RCC_CFGR_SWS_PLL (0x2UL << 2)
#define RCC_AHB1ENR_GPIOAEN (1UL << 0)
#define RCC_APB2ENR_USART1EN (1UL << 4)

/* STM32F4 GPIO port A, 0x40020000 (RM0090 8.4): MODER 2 bits per pin (10: alternate function), AFR[0]
 * pins 0-7 and AFR[1] pins 8-15, 4 bits per pin. */
typedef struct {
    volatile uint32_t MODER;   /* 0x00 */
    volatile uint32_t OTYPER;  /* 0x04 */
    volatile uint32_t OSPEEDR; /* 0x08 */
    volatile uint32_t PUPDR;   /* 0x0C */
    volatile uint32_t IDR;     /* 0x10 */
    volatile uint32_t ODR;     /* 0x14 */
    volatile uint32_t BSRR;    /* 0x18 */
    volatile uint32_t LCKR;    /* 0x1C */
    volatile uint32_t AFR[2];  /* 0x20, 0x24 */
} GPIO_Type;
#define GPIOA ((GPIO_Type *)0x40020000UL)

/* STM32F4 USART1, 0x40011000 (RM0090 30.6). */
typedef struct {
    volatile uint32_t SR;  /* 0x00 status */
    volatile uint32_t DR;  /* 0x04 data */
    volatile uint32_t BRR; /* 0x08 baud rate */
    volatile uint32_t CR1; /* 0x0C control 1 */
} USART_Type;
#define USART1 ((USART_Type *)0x40011000UL)
#define USART_SR_TXE (1UL << 7) /* the data register can take the next character */
#define USART_CR1_TE (1UL << 3)
#define USART_CR1_UE (1UL << 13)

/* STM32F4 flash interface, 0x40023C00 (RM0090 3.9): ACR holds the wait states (LATENCY) and the ART
 * accelerator (instruction and data caches, prefetch). */
typedef struct {
    volatile uint32_t ACR; /* 0x00 access control */
} FLASH_Type;
#define FLASH ((FLASH_Type *)0x40023C00UL)
#define FLASH_ACR_LATENCY_Msk 0x7UL
#define FLASH_ACR_PRFTEN (1UL << 8)
#define FLASH_ACR_ICEN (1UL << 9)
#define FLASH_ACR_DCEN (1UL << 10)

#endif /* BOARD_REGISTERS_H */
