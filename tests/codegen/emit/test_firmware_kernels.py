"""codegen.emit.firmware_kernels: the rewrite of CasADi's C into the firmware kernels is exact and refuses
the unexpected."""

from __future__ import annotations

import re
import subprocess
from pathlib import Path
from string import Template

import numpy as np
import pytest

from codegen.emit import firmware_kernels as fw
from smcimm.sim.compiled.toolchain import STRICT_FLAGS, compile_c, find_compiler
from tests.controller_cases import default_constants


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
        assert body in text  # CasADi's body, character for character
        assert kernel.text.splitlines()[1] == (
            f"static int {fw.kernel_name(kernel.name)}(const casadi_real** arg, casadi_real** res) {{"
        )
    joined = "\n".join(k.text for k in kernels)
    assert "CASADI_SYMBOL_EXPORT" not in joined and "_sparsity_in" not in joined


@pytest.mark.parametrize(
    "injected, message",
    [
        ("  w[0] = 1;\n", "uses iw, w or mem"),
        ("  a00=arg[42]? arg[42][0] : 0;\n", r"arg\[42\] beyond"),
        ("  a00=pow(a00, 2.);\n", "calls"),
    ],
)
def test_a_kernel_the_rewrite_cannot_drop_to_arg_res_is_refused(casadi_output, injected, message):
    text, functions = casadi_output
    head = (
        "static int casadi_f0(const casadi_real** arg, casadi_real** res, casadi_int* iw, casadi_real* w, "
        "int mem) {\n"
    )
    assert head in text
    with pytest.raises(fw.FirmwareRewriteError, match=message):
        fw.extract_kernels(text.replace(head, head + injected, 1), functions)
    with pytest.raises(fw.FirmwareRewriteError, match="no kernel"):
        fw.extract_kernels(text.replace("return casadi_f0(arg", "return casadi_f9(arg", 1), functions)


@pytest.mark.parametrize(
    "constant",
    [
        "2.",
        "0.",
        "100.",
        "5.0000000000000000e-01",
        "1.0000000000000000e-04",
        "5.9224179722768021e+01",
        "1.3656535681549998e-02",
        "1e-300",
        "3.0e+38",
        "1.0000000000000001e-09",
        "16777217.",
        "0.1",
    ],
)
def test_float_constants_have_exactly_the_value_float_gives_the_double(constant):
    text = fw.float_literal(constant)
    assert text.endswith("f")
    assert np.float32(text[:-1]) == np.float32(float(constant))


def test_float_constants_exact_over_random_doubles():
    rng = np.random.default_rng(7)
    values = np.concatenate(
        [rng.standard_normal(2000) * 10.0 ** rng.integers(-30, 30, 2000), rng.uniform(-1, 1, 500)]
    )
    for value in values:
        text = fw.float_literal(f"{abs(value):.16e}")
        assert np.float32(text[:-1]) == np.float32(float(f"{abs(value):.16e}")), (value, text)


def test_constants_beyond_float_are_refused():
    with pytest.raises(fw.FirmwareRewriteError, match="not finite"):
        fw.float_literal("1.0000000000000000e+39")


def test_single_precision_rewrites_constants_and_math_and_nothing_else():
    double = (
        "  a01=casadi_fabs(a02);\n  a03=(a04*5.0000000000000000e-01);\n  a05=sqrt(exp(a06));\n"
        "  a07=arg[2]? arg[2][10] : 0;\n"
    )
    assert fw.single_precision(double) == (
        "  a01=casadi_fabs(a02);\n  a03=(a04*0.5f);\n  a05=sqrtf(expf(a06));\n  a07=arg[2]? arg[2][10] : 0;\n"
    )


_SPECIAL = (
    "0.0",
    "-0.0",
    "1.0",
    "-1.0",
    "0.5",
    "-2.0",
    "1e-300",
    "-1e-300",
    "4.9e-324",
    "-4.9e-324",
    "1e300",
    "-1e300",
    "1.7976931348623157e308",
    "-1.7976931348623157e308",
    "INFINITY",
    "-INFINITY",
    "NAN",
    "-NAN",
    "1e-40",
    "3.4028234663852886e38",
    "1.401298464324817e-45",
)
_MIN_MAX_PROGRAM = """#include <math.h>
#include <stdio.h>
#include <stdint.h>
#include <string.h>
#define casadi_real REAL
${helpers}
static const REAL values[] = {${values}};
static unsigned long long bits(REAL v) { BITS b; memcpy(&b, &v, sizeof v); return b; }
int main(void) {
  size_t i, j, n = sizeof values / sizeof values[0];
  for (i = 0; i < n; ++i) for (j = 0; j < n; ++j) {
    volatile REAL x = values[i], y = values[j];
    printf("%zu %zu %llx %llx %llx %llx\\n", i, j, bits(casadi_fmax(x, y)), bits(LIBM_MAX(x, y)),
           bits(casadi_fmin(x, y)), bits(LIBM_MIN(x, y)));
  }
  return 0;
}
"""


@pytest.mark.parametrize("real, fmax, fmin", [("double", "fmax", "fmin"), ("float", "fmaxf", "fminf")])
def test_inline_min_max_returns_what_libm_returns_for_every_pair_of_special_values(
    tmp_path, real, fmax, fmin
):
    """The compare-and-select fmax/fmin of the single kernels against the host's libm on every pair of
    special values (signed zeros, subnormals, extremes, infinities, NaNs), in float and in double:
    identical bits, except that two NaNs need only give a NaN, and a +0/-0 tie (sign unspecified by
    C99 F.9.9.2) gives y, which the host's libm need not."""
    helpers, _ = fw.extract_kernels(*_casadi_output_once())
    text = "\n".join(fw.inline_min_max([h for h in helpers if "casadi_fm" in h]))
    assert not re.search(r"\bfm(ax|in)f?\(", text)
    suffix = "f" if real == "float" else ""
    values = ", ".join(v if v.lstrip("-") in ("INFINITY", "NAN") else v + suffix for v in _SPECIAL)
    source = tmp_path / "minmax.c"
    source.write_text(Template(_MIN_MAX_PROGRAM).substitute(helpers=text, values=values))
    exe = compile_c(
        [source],
        tmp_path / "minmax",
        flags=[
            *STRICT_FLAGS[:-1],
            # The float variant's values include double extremes, out of float's range on purpose
            # (GCC's -Woverflow, Clang's -Wliteral-range).
            "-Wno-overflow",
            *(["-Wno-literal-range"] if "clang" in Path(find_compiler()).name else []),
            f"-DREAL={real}",
            f"-DLIBM_MAX={fmax}",
            f"-DLIBM_MIN={fmin}",
            f"-DBITS={'uint64_t' if real == 'double' else 'uint32_t'}",
        ],
    )
    dtype = np.float64 if real == "double" else np.float32
    udtype = np.uint64 if real == "double" else np.uint32
    checked = 0
    for line in subprocess.run([str(exe)], capture_output=True, text=True, check=True).stdout.splitlines():
        i, j, *results = line.split()
        with np.errstate(over="ignore"):  # 1e300 in float: inf, as the C literal 1e300f
            x, y = (
                np.array(float(_SPECIAL[int(k)].replace("INFINITY", "inf").replace("NAN", "nan")), dtype)
                for k in (i, j)
            )
        helper_max, libm_max, helper_min, libm_min = (
            np.array(int(r, 16), udtype).view(dtype) for r in results
        )
        for helper, libm in ((helper_max, libm_max), (helper_min, libm_min)):
            if np.isnan(x) and np.isnan(y):
                assert np.isnan(helper) and np.isnan(libm)
            elif x == y == 0 and np.signbit(x) != np.signbit(y):
                assert helper == 0 and np.signbit(helper) == np.signbit(y)
            else:
                assert helper.tobytes() == libm.tobytes(), (
                    real,
                    _SPECIAL[int(i)],
                    _SPECIAL[int(j)],
                    helper,
                    libm,
                )
            checked += 1
    assert checked == 2 * len(_SPECIAL) ** 2


def _casadi_output_once():
    functions = fw.firmware_step_functions(default_constants())
    return fw.casadi_text(functions), functions


def test_the_single_kernels_call_no_out_of_line_min_max_and_the_double_ones_keep_c99s():
    single, _ = fw.firmware_kernels(default_constants(), "single")
    double, _ = fw.firmware_kernels(default_constants(), "double")
    assert not re.search(r"\bfm(ax|in)f?\(", single) and re.search(r"casadi_fmax\([vl]\d+", single)
    assert "return fmax(x, y);" in double and "return fmin(x, y);" in double


def test_min_max_rewrite_refuses_a_helper_of_another_form():
    with pytest.raises(fw.FirmwareRewriteError, match="casadi_fmax"):
        fw.inline_min_max(
            ["static casadi_real casadi_fmax(casadi_real x, casadi_real y) {\n  return x;\n}\n"]
        )


_TOY_KERNEL = """/* toy */
static int smcimm_kernel_toy(const casadi_real** arg, casadi_real** res) {
  casadi_real a00, a01, a02, a03;
  a00=arg[0]? arg[0][0] : 0;
  a01=arg[0]? arg[0][1] : 0;
  a02=(a00/a01);
  if (res[0]!=0) res[0][0]=a02;
  a03=(a00-a01);
%s  a02=(a02*a03);
  a01=(a02+a01);
  if (res[1]!=0) res[1][0]=a01;
  return 0;
}
"""


def test_reload_inputs_reads_far_values_again_and_keeps_near_ones():
    """Within the window a value is used from its local; beyond it, an input is loaded again, a
    one-instruction operation of inputs computed again and a stored output loaded back; mirrored
    outputs are stored twice; no null-array test is left."""
    from codegen.emit.kernel_rewrite import reload_inputs

    near = reload_inputs(_TOY_KERNEL % "", reuse_window=10, mirrors={1: 2})
    assert "?" not in near and "!=0" not in near and "=res[" not in near
    assert near.count("=arg[0][0];") == 1 and near.count("=arg[0][1];") == 1
    assert near.count("=(l0/l1);") == 1 and re.search(r"res\[1\]\[0\]=(v\d+);\n  res\[2\]\[0\]=\1;", near)
    far = reload_inputs(_TOY_KERNEL % "".join("  a03=(a03*a03);\n" for _ in range(4)), reuse_window=2)
    assert far.count("=arg[0][0];") == 2 and far.count("=arg[0][1];") == 3  # loaded again beyond the window
    assert far.count("=(l0/l1);") == 1 and far.count("=res[0][0];") == 1  # the division loaded back


def test_reload_inputs_refuses_statements_it_does_not_know():
    from codegen.emit.kernel_rewrite import KernelRewriteError, reload_inputs

    with pytest.raises(KernelRewriteError, match="unexpected kernel statement"):
        reload_inputs(_TOY_KERNEL % "  w[0]=a00;\n")


_SELECTION_PROGRAM = """#include <math.h>
#include <stdio.h>
#include <stdint.h>
#include <string.h>
#define casadi_real double
${casadi}
${merged}
static const double values[] = {0.0, -0.0, 1.0, -1.0, INFINITY, -INFINITY, NAN};
static unsigned long long bits(double v) { uint64_t b; memcpy(&b, &v, sizeof v); return b; }
int main(void) {
  size_t i, j, k, n = sizeof values / sizeof values[0];
  for (i = 0; i < n; ++i) for (j = 0; j < n; ++j) for (k = 0; k < n; ++k) {
    double in[3], a[2], b[2];
    const casadi_real *arg[1];
    casadi_real *res_a[2], *res_b[2];
    in[0] = values[i]; in[1] = values[j]; in[2] = values[k];
    arg[0] = in; res_a[0] = &a[0]; res_a[1] = &a[1]; res_b[0] = &b[0]; res_b[1] = &b[1];
    casadi_kernel(arg, res_a);
    merged_kernel(arg, res_b);
    printf("%llx %llx %llx %llx\\n", bits(a[0]), bits(b[0]), bits(a[1]), bits(b[1]));
  }
  return 0;
}
"""


def test_merged_selections_give_casadis_results_up_to_the_sign_of_a_selected_zero(tmp_path):
    """``if_else(c, x, y)`` as CasADi writes it, ``(c?x:0)+(!c?y:0)``, against the merged ``c?x:y``
    on every triple of signed zeros, ones, infinities and NaN: the same bits, except the sign of a
    zero (a selected -0 that CasADi's sum makes +0, and the products of it)."""
    import casadi as ca

    from codegen.emit.kernel_rewrite import merged_kernel

    v = ca.SX.sym("v", 3)
    toy = ca.Function(
        "toy", [v], [ca.if_else(v[0] < v[1], v[1], v[2]) * v[0], ca.if_else(v[0] < v[1], v[2], v[0])]
    )
    _, (kernel,) = fw.extract_kernels(fw.casadi_text([toy]), [toy])
    merged = merged_kernel(kernel.text)
    assert kernel.text.count("(!") == 2 and "(!" not in merged and ":0)" not in merged
    assert len(re.findall(r"=\(v\d+\?\w+:\w+\);", merged)) == 2
    name = fw.kernel_name("toy")
    source = tmp_path / "selection.c"
    source.write_text(
        Template(_SELECTION_PROGRAM).substitute(
            casadi=kernel.text.replace(name, "casadi_kernel"), merged=merged.replace(name, "merged_kernel")
        )
    )
    exe = compile_c([source], tmp_path / "selection", flags=list(STRICT_FLAGS))
    lines = subprocess.run([str(exe)], capture_output=True, text=True, check=True).stdout.split("\n")[:-1]
    assert len(lines) == 7**3
    signed_zeros = 0
    for line in lines:
        words = [int(w, 16) for w in line.split()]
        for casadi_bits, merged_bits in zip(words[::2], words[1::2]):
            if casadi_bits != merged_bits:
                assert casadi_bits in (0, 1 << 63) and merged_bits in (0, 1 << 63), line
                signed_zeros += 1
    assert signed_zeros > 0  # the one difference does occur, and only it


def test_in_place_order_is_checked_on_the_kernel_as_compiled():
    """An output sharing an input's array: accepted when every read of the input precedes the output's
    first write in the rewritten text, refused otherwise; the generated first step passes (tested by
    generating it)."""
    from codegen.emit.kernel_rewrite import KernelRewriteError, check_reads_before_writes, merged_kernel

    text = merged_kernel(_TOY_KERNEL % "")
    check_reads_before_writes(text, [(1, 0)], "toy")  # arg[0] read only before res[1] is written
    late_read = text.replace("  return 0;", "  res[0][0]=arg[0][1];\n  return 0;")
    with pytest.raises(
        KernelRewriteError, match="res\\[0\\] is written .* before the last read of arg\\[0\\]"
    ):
        check_reads_before_writes(late_read, [(0, 0)], "toy")
    fw.firmware_kernels(default_constants())  # the first step's y_hold: in place, checked


def test_a_kernel_storing_an_element_twice_is_refused():
    from codegen.emit.kernel_rewrite import KernelRewriteError, reload_inputs

    twice = _TOY_KERNEL % "  if (res[0]!=0) res[0][0]=a03;\n"
    with pytest.raises(KernelRewriteError, match="stored twice"):
        reload_inputs(twice)
