"""The firmware kit's examples: ``generated/example_main.c`` and the board example in
``generated/board/stm32f4/``.

``example_main.c`` is a short, deterministic closed loop on the embedded API (host C, double). Its
plant is the linear model of the generated matrices (``eha_matrices.h``): mode 0 until
:data:`FAULT_STEP`, then mode 1; the measurement is the true state except for a lost velocity
measurement (NaN) at :data:`NAN_STEP`. The desired trajectory is a ramp. Every printed number uses
``%.17g`` so that the test (tests/codegen/emit/test_firmware_api.py) can compare it exactly with Python.

The board example is for an STM32F405/407: a SysTick-driven control loop at 1/T on a Cortex-M4F at
168 MHz running the single-precision firmware API, each step timed by the DWT cycle counter, with the
CMake toolchain file, linker script and start-up a bare-metal build needs (no vendor HAL:
``registers.h`` defines the few core and STM32F4 registers under their CMSIS names). The files are
generated rather than copied so that they follow the model: the SysTick reload is HCLK * T, the API
and header names are the single precision's, and the initial state is ``example_main.c``'s. Every file
carries the DO-NOT-EDIT banner; a user copies the folder out to change it (docs/firmware.md, "Board
example"). ``tests/targets/test_board.py`` builds it with CMake and runs it on QEMU's
``netduinoplus2`` (an STM32F405).
"""

from __future__ import annotations

from codegen.emit.c_template import render
from codegen.emit.precision import SINGLE
from codegen.emit.tree import banner

__all__ = [
    "STEPS",
    "FAULT_STEP",
    "NAN_STEP",
    "INITIAL_STATE",
    "example_text",
    "desired",
    "BOARD_DIR",
    "BOARD_HCLK_HZ",
    "BOARD_DEFAULT_TICKS",
    "BOARD_N_IRQ",
    "STM32F405_IRQS",
    "board_tick_clocks",
    "board_texts",
    "board_outputs",
]

STEPS = 40
FAULT_STEP = 20
NAN_STEP = 10
INITIAL_STATE = (0.0702, 0.0, 0.0)


def desired(k: int, sample_time: float) -> tuple[float, float, float]:
    """The example's desired state at step k (same arithmetic as the C function)."""
    return (0.07 + 0.01 * (k * sample_time), 0.01, 0.0)


def example_text() -> str:
    """Text of ``example_main.c`` (without banner), from the template ``templates/example_main.c``."""
    x0 = {f"x0_{i}": repr(v) for i, v in enumerate(INITIAL_STATE)}
    return render("example_main.c", steps=STEPS, fault_step=FAULT_STEP, nan_step=NAN_STEP, **x0)


#: Folder of the board example inside ``generated/``.
BOARD_DIR = "board/stm32f4"
#: Core clock the example sets up (the PLL from the 16 MHz HSI) [Hz]; the STM32F405/407's maximum.
BOARD_HCLK_HZ = 168_000_000
#: Control steps before the example reports (1 s at T = 1e-4 s); ``-DBOARD_TICKS=N`` overrides it.
BOARD_DEFAULT_TICKS = 10_000
#: The STM32F405/407's peripheral interrupts in vector-table order, IRQ 0 .. 81 (RM0090 table 61, the
#: CMSIS ``*_IRQHandler`` names without the suffix); None: reserved (79 is CRYP on the F415/417 only).
STM32F405_IRQS = (
    *("WWDG", "PVD", "TAMP_STAMP", "RTC_WKUP", "FLASH", "RCC"),
    *(f"EXTI{i}" for i in range(5)),
    *(f"DMA1_Stream{i}" for i in range(7)),
    *("ADC", "CAN1_TX", "CAN1_RX0", "CAN1_RX1", "CAN1_SCE", "EXTI9_5"),
    *("TIM1_BRK_TIM9", "TIM1_UP_TIM10", "TIM1_TRG_COM_TIM11", "TIM1_CC", "TIM2", "TIM3", "TIM4"),
    *("I2C1_EV", "I2C1_ER", "I2C2_EV", "I2C2_ER", "SPI1", "SPI2", "USART1", "USART2", "USART3"),
    *("EXTI15_10", "RTC_Alarm", "OTG_FS_WKUP", "TIM8_BRK_TIM12", "TIM8_UP_TIM13", "TIM8_TRG_COM_TIM14"),
    *("TIM8_CC", "DMA1_Stream7", "FSMC", "SDIO", "TIM5", "SPI3", "UART4", "UART5", "TIM6_DAC", "TIM7"),
    *(f"DMA2_Stream{i}" for i in range(5)),
    *("ETH", "ETH_WKUP", "CAN2_TX", "CAN2_RX0", "CAN2_RX1", "CAN2_SCE", "OTG_FS"),
    *(f"DMA2_Stream{i}" for i in range(5, 8)),
    *("USART6", "I2C3_EV", "I2C3_ER", "OTG_HS_EP1_OUT", "OTG_HS_EP1_IN", "OTG_HS_WKUP", "OTG_HS"),
    *("DCMI", None, "HASH_RNG", "FPU"),
)
#: Peripheral interrupts of the vector table.
BOARD_N_IRQ = len(STM32F405_IRQS)
#: SysTick's reload register is 24 bits wide (ARMv7-M B3.3.3): the largest period in clocks.
_SYSTICK_MAX_CLOCKS = 1 << 24

#: Generated name -> (template name, the placeholders it takes). CMake's file name does not end in
#: ``.cmake``, which selects the ``@name@`` placeholders; the template's does.
_TEMPLATES = {
    "CMakeLists.txt": ("board_stm32f4_CMakeLists.cmake", ("tick_hz", "tick_clocks", "default_ticks")),
    "arm-none-eabi-cortex-m4f.cmake": ("board_stm32f4_toolchain.cmake", ()),
    "stm32f405.ld": ("board_stm32f4.ld", ()),
    "startup.c": ("board_stm32f4_startup.c", ("n_irq", "last_irq", "irq_declarations", "irq_entries")),
    "main.c": (
        "board_stm32f4_main.c",
        ("header", "api", "tick_hz", "tick_clocks", "sample_time_f", "default_ticks", "x0_0", "x0_1", "x0_2"),
    ),
    "registers.h": ("board_stm32f4_registers.h", ()),
    "report.h": ("board_stm32f4_report.h", ()),
    "report_semihosting.c": ("board_stm32f4_report_semihosting.c", ()),
    "report_uart.c": ("board_stm32f4_report_uart.c", ()),
    "board_io.h": ("board_stm32f4_io.h", ("sample_time",)),
    "plant_sim.c": ("board_stm32f4_plant_sim.c", ()),
}


def board_tick_clocks(sample_time: float) -> int:
    """SysTick period of the loop in core clocks, HCLK * T rounded to a clock.

    Parameters
    ----------
    sample_time : float
        T [s].

    Returns
    -------
    int
        Clocks per step at :data:`BOARD_HCLK_HZ`, the step's budget.

    Raises
    ------
    ValueError
        T outside what the 24-bit SysTick counts at 168 MHz (6 ns .. 0.0998 s).
    """
    clocks = round(BOARD_HCLK_HZ * sample_time)
    if not 2 <= clocks <= _SYSTICK_MAX_CLOCKS:
        raise ValueError(
            f"sample_time {sample_time!r} s: the board example's SysTick needs 2..{_SYSTICK_MAX_CLOCKS} "
            f"clocks at {BOARD_HCLK_HZ} Hz per step, got {clocks}"
        )
    return clocks


def _irq_declarations() -> str:
    """One weak alias of ``Default_Handler`` per peripheral interrupt handler."""
    return "\n".join(
        f'void {name}_IRQHandler(void) __attribute__((weak, alias("Default_Handler")));'
        for name in STM32F405_IRQS
        if name is not None
    )


def _irq_entries() -> str:
    """The vector table's peripheral entries, one per line with its IRQ number."""
    return "\n".join(
        f"    0U, /* {i}: reserved */" if name is None else f"    (uintptr_t){name}_IRQHandler, /* {i} */"
        for i, name in enumerate(STM32F405_IRQS)
    )


def board_texts(sample_time: float) -> dict[str, str]:
    """Every file of the board example (without banner): name relative to :data:`BOARD_DIR` -> text.

    Parameters
    ----------
    sample_time : float
        T [s] of the model: the loop's period.

    Returns
    -------
    dict of str -> str
    """
    tick_clocks = board_tick_clocks(sample_time)
    values = {
        "header": f"{SINGLE.stem}.h",
        "api": SINGLE.api,
        "tick_hz": round(1.0 / sample_time),
        "tick_clocks": tick_clocks,
        "sample_time": repr(sample_time),
        "sample_time_f": f"{sample_time!r}f",
        "default_ticks": BOARD_DEFAULT_TICKS,
        "n_irq": BOARD_N_IRQ,
        "last_irq": BOARD_N_IRQ - 1,
        "irq_entries": _irq_entries(),
        "irq_declarations": _irq_declarations(),
        **{f"x0_{i}": repr(v) for i, v in enumerate(INITIAL_STATE)},
    }
    return {
        name: render(template, **{key: values[key] for key in keys})
        for name, (template, keys) in _TEMPLATES.items()
    }


def _banner(name: str, source_hash: str) -> str:
    """The DO-NOT-EDIT banner in the comment syntax of ``name``'s language."""
    if name.endswith((".cmake", ".txt")):
        return banner(source_hash, comment="#")
    if name.endswith(".ld"):  # GNU ld scripts have block comments only
        return "/*\n" + banner(source_hash, comment=" *") + " */\n"
    return banner(source_hash)


def board_outputs(source_hash: str, sample_time: float) -> dict[str, bytes]:
    """The board example's files for ``generated/``: ``board/stm32f4/NAME`` -> exact bytes, with banners.

    Parameters
    ----------
    source_hash : str
        ``sha256:...`` of the generator's inputs.
    sample_time : float
        T [s].

    Returns
    -------
    dict of str -> bytes
    """
    return {
        f"{BOARD_DIR}/{name}": (_banner(name, source_hash) + text).encode("utf-8")
        for name, text in sorted(board_texts(sample_time).items())
    }
