"""The firmware files' compiler contract: the flags the generated build fragments (``smcimm.mk``,
``smcimm.cmake``) give, and the warnings every firmware file passes on its own.

The generator's own copy: ``codegen`` never imports the runtime, whose compile helper
(``smcimm.sim.compiled.toolchain``) builds the simulation library with its own flags.
"""

from __future__ import annotations

__all__ = ["C_STANDARD", "EMBEDDED_WARNINGS", "SINGLE_WARNINGS", "GCC_OPTIMISATION"]

#: ISO C99: no FMA contraction unless asked, and the standard the generated C is written to.
C_STANDARD = "-std=c99"
#: Warnings every firmware file (the embedded API, either precision) passes on its own, with -std=c99.
EMBEDDED_WARNINGS = ("-Wall", "-Wextra", "-Wpedantic", "-Werror", "-Wmissing-prototypes")
#: Warnings the single-precision API passes besides: no float is promoted to double, no implicit
#: conversion loses precision (so no double operation is compiled in).
SINGLE_WARNINGS = (*EMBEDDED_WARNINGS, "-Wdouble-promotion", "-Wfloat-conversion")
#: GCC optimisation flags the target counts are measured with (besides -O2), neither of which changes a
#: result: no errno (the API never reads it; GCC then compiles sqrt to the bare instruction, not to
#: the instruction and a test of its argument), and registers renamed after allocation. GCC only:
#: the fragments give them on their own, apart from the flags every compiler is checked with.
GCC_OPTIMISATION = ("-fno-math-errno", "-frename-registers")
