"""The firmware files' compiler contract: the flags the generated build fragments (``smcimm.mk``,
``smcimm.cmake``) give, and the warnings every firmware file passes on its own.

The generator's own copy: ``codegen`` never imports the runtime, whose compile helper
(``smcimm.sim.compiled.toolchain``) builds the simulation library with its own flags.
"""

from __future__ import annotations

__all__ = ["C_STANDARD", "STRICT_WARNINGS", "EMBEDDED_WARNINGS", "SINGLE_WARNINGS", "GCC_OPTIMISATION"]

#: ISO C99: no FMA contraction unless asked, and the standard the generated C is written to.
C_STANDARD = "-std=c99"
#: Warnings every generated C file and header passes on its own with -std=c99, under GCC and Clang
#: (tests/codegen/emit/test_strict_warnings.py): CasADi's simulation file ``smcimm_step.c`` and the
#: rollouts too, once codegen.emit.casadi_c has marked CasADi's unused parameters and made its truth
#: tests explicit. -Wconversion: no implicit conversion changes a value (Clang's -Wfloat-conversion
#: part of it reports a double used as a truth value); -Wshadow: no local hides another name.
STRICT_WARNINGS = ("-Wall", "-Wextra", "-Wpedantic", "-Wconversion", "-Wshadow", "-Werror")
#: Warnings every firmware file (the embedded API, either precision, and the example) passes besides:
#: every function with external linkage has a prototype (CasADi's simulation file does not: its
#: helpers and API are declared in no header it includes).
EMBEDDED_WARNINGS = (*STRICT_WARNINGS, "-Wmissing-prototypes")
#: Warnings the single-precision API passes besides: no float is promoted to double, no implicit
#: conversion loses precision (so no double operation is compiled in).
SINGLE_WARNINGS = (*EMBEDDED_WARNINGS, "-Wdouble-promotion", "-Wfloat-conversion")
#: GCC optimisation flags the target counts are measured with (besides -O2), neither of which changes a
#: result: no errno (the API never reads it; GCC then compiles sqrt to the bare instruction, not to
#: the instruction and a test of its argument), and registers renamed after allocation. GCC only:
#: the fragments give them on their own, apart from the flags every compiler is checked with.
GCC_OPTIMISATION = ("-fno-math-errno", "-frename-registers")
