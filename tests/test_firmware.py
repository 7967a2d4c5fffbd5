"""codegen.firmware: the rewrite of CasADi's C into the firmware kernels is exact and refuses the unexpected."""

from __future__ import annotations

import numpy as np
import pytest

from codegen import firmware as fw
from controller_cases import default_constants


@pytest.fixture(scope="module")
def casadi_output():
    functions = fw.firmware_step_functions(default_constants())
    return fw.casadi_text(functions), functions


def test_kernels_keep_casadis_bodies_and_drop_the_api(casadi_output):
    text, functions = casadi_output
    helpers, kernels = fw.extract_kernels(text, functions)
    assert [k.name for k in kernels] == list(fw.FIRMWARE_STEPS)
    assert all(h.startswith("static casadi_real casadi_") for h in helpers)
    for kernel, function in zip(kernels, functions):
        assert (kernel.n_in, kernel.n_out) == (function.n_in(), function.n_out())
        body = kernel.text.split("{", 1)[1]
        assert body in text                       # CasADi's body, character for character
        assert kernel.text.splitlines()[1] == (f"static int {fw.kernel_name(kernel.name)}(const casadi_real** arg, "
                                               "casadi_real** res) {")
    joined = "\n".join(k.text for k in kernels)
    assert "CASADI_SYMBOL_EXPORT" not in joined and "_sparsity_in" not in joined


@pytest.mark.parametrize("injected, message", [
    ("  w[0] = 1;\n", "uses iw, w or mem"),
    ("  a00=arg[42]? arg[42][0] : 0;\n", r"arg\[42\] beyond"),
    ("  a00=pow(a00, 2.);\n", "calls"),
])
def test_a_kernel_the_rewrite_cannot_drop_to_arg_res_is_refused(casadi_output, injected, message):
    text, functions = casadi_output
    head = "static int casadi_f0(const casadi_real** arg, casadi_real** res, casadi_int* iw, casadi_real* w, int mem) {\n"
    assert head in text
    with pytest.raises(fw.FirmwareRewriteError, match=message):
        fw.extract_kernels(text.replace(head, head + injected, 1), functions)
    with pytest.raises(fw.FirmwareRewriteError, match="no kernel"):
        fw.extract_kernels(text.replace("return casadi_f0(arg", "return casadi_f9(arg", 1), functions)


@pytest.mark.parametrize("constant", ["2.", "0.", "100.", "5.0000000000000000e-01", "1.0000000000000000e-04",
                                      "5.9224179722768021e+01", "1.3656535681549998e-02", "1e-300", "3.0e+38",
                                      "1.0000000000000001e-09", "16777217.", "0.1"])
def test_float_constants_have_exactly_the_value_float_gives_the_double(constant):
    text = fw.float_literal(constant)
    assert text.endswith("f")
    assert np.float32(text[:-1]) == np.float32(float(constant))


def test_float_constants_exact_over_random_doubles():
    rng = np.random.default_rng(7)
    values = np.concatenate([rng.standard_normal(2000) * 10.0 ** rng.integers(-30, 30, 2000),
                             rng.uniform(-1, 1, 500)])
    for value in values:
        text = fw.float_literal(f"{abs(value):.16e}")
        assert np.float32(text[:-1]) == np.float32(float(f"{abs(value):.16e}")), (value, text)


def test_constants_beyond_float_are_refused():
    with pytest.raises(fw.FirmwareRewriteError, match="not finite"):
        fw.float_literal("1.0000000000000000e+39")


def test_single_precision_rewrites_constants_and_math_and_nothing_else():
    double = "  a01=casadi_fabs(a02);\n  a03=(a04*5.0000000000000000e-01);\n  a05=sqrt(exp(a06));\n  a07=arg[2]? arg[2][10] : 0;\n"
    assert fw.single_precision(double) == ("  a01=casadi_fabs(a02);\n  a03=(a04*0.5f);\n  a05=sqrtf(expf(a06));\n"
                                          "  a07=arg[2]? arg[2][10] : 0;\n")
