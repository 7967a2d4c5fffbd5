"""The board example's generator (codegen.emit.example): file set, banners in each file's comment syntax,
the SysTick period from T, the STM32F405 vector table. Built and run: tests/targets/test_board.py."""

from __future__ import annotations

import re

import pytest

from codegen.emit.example import (
    BOARD_DIR,
    BOARD_N_IRQ,
    STM32F405_IRQS,
    board_outputs,
    board_texts,
    board_tick_clocks,
)
from tests.conftest import REPOSITORY

HASH = "sha256:" + "0" * 64


def test_every_file_has_the_banner_in_its_own_comment_syntax():
    files = board_outputs(HASH, 1e-4)
    assert {name.rsplit("/", 1)[0] for name in files} == {BOARD_DIR}
    for name, content in files.items():
        text = content.decode()
        if name.endswith((".txt", ".cmake")):
            assert text.startswith("# DO NOT EDIT"), name
        elif name.endswith(".ld"):  # GNU ld reads only block comments
            assert text.startswith("/*\n * DO NOT EDIT") and "//" not in text, name
        else:
            assert text.startswith("// DO NOT EDIT"), name
        assert HASH in text.splitlines()[1] + text.splitlines()[2], name


def test_generated_tree_holds_the_board_files():
    committed = {
        p.relative_to(REPOSITORY / "generated").as_posix()
        for p in (REPOSITORY / "generated" / BOARD_DIR).iterdir()
    }
    assert committed == set(board_outputs(HASH, 1e-4))


@pytest.mark.parametrize(("sample_time", "clocks"), [(1e-4, 16_800), (1e-3, 168_000), (5e-5, 8_400)])
def test_systick_period_is_hclk_times_t(sample_time, clocks):
    assert board_tick_clocks(sample_time) == clocks
    assert f"#define BOARD_TICK_CLOCKS {clocks}UL" in board_texts(sample_time)["main.c"]


@pytest.mark.parametrize("sample_time", [0.1, 1e-9])
def test_a_period_systick_cannot_count_is_one_line_naming_t(sample_time):
    with pytest.raises(ValueError, match=r"^sample_time .* got \d+$"):
        board_tick_clocks(sample_time)


def test_vector_table_has_the_82_stm32f405_interrupts_in_order():
    startup = board_texts(1e-4)["startup.c"]
    table = startup[startup.index("IRQ 0 .. 81") : startup.index("};", startup.index("vector_table["))]
    numbers = [int(n) for n in re.findall(r"^    \S+, /\* (\d+)", table, flags=re.MULTILINE)]
    assert numbers == list(range(BOARD_N_IRQ)) and BOARD_N_IRQ == 82
    assert "(uintptr_t)ADC_IRQHandler, /* 18 */" in table and "(uintptr_t)FPU_IRQHandler, /* 81 */" in table
    assert "    0U, /* 79: reserved */" in table  # CRYP: F415/417 only
    assert STM32F405_IRQS.count(None) == 1
