"""Every generated C file and header compiles warning-free under GCC and Clang with the project's warning
sets as errors (codegen.emit.cflags): CasADi's simulation file and the rollouts with STRICT_WARNINGS, the
firmware files with EMBEDDED_WARNINGS, the single-precision ones with SINGLE_WARNINGS; and the C the
package ships beside them (the single-precision closed loop, which includes the generated headers).

A compiler that is not installed is skipped, except in CI (``$CI`` set), where it fails: ``.ci/run`` is to
check both.
"""

from __future__ import annotations

import os
import shutil
import subprocess

import pytest

from codegen.emit.cflags import C_STANDARD, EMBEDDED_WARNINGS, SINGLE_WARNINGS, STRICT_WARNINGS
from tests.conftest import REPOSITORY

GENERATED = REPOSITORY / "generated"
COMPILERS = ("gcc", "clang")

#: The warnings each generated C file is held to, by name: every .c and .h of generated/ is listed (a new
#: file fails :func:`test_every_generated_c_file_has_a_warning_set` until it is given one). A header is
#: compiled as a translation unit that includes it.
WARNINGS = {
    "smcimm_step.c": STRICT_WARNINGS,
    "smcimm_step.h": STRICT_WARNINGS,
    "smcimm_step_private.h": STRICT_WARNINGS,
    "smcimm_rollout.c": STRICT_WARNINGS,
    # Double precision by design (the simulated physics), included beside the single-precision API.
    "smcimm_plant.h": SINGLE_WARNINGS,
    "eha_matrices.h": SINGLE_WARNINGS,
    "example_main.c": EMBEDDED_WARNINGS,
    "smcimm_embedded.c": EMBEDDED_WARNINGS,
    "smcimm_embedded.h": EMBEDDED_WARNINGS,
    "smcimm_embedded_f32.c": SINGLE_WARNINGS,
    "smcimm_embedded_f32.h": SINGLE_WARNINGS,
}
#: The package's own C that includes generated files, and its warnings.
SHIPPED = {REPOSITORY / "src/smcimm/sim/compiled/c/f32_rollout.c": SINGLE_WARNINGS}


def test_every_generated_c_file_has_a_warning_set():
    names = {p.name for p in GENERATED.iterdir() if p.suffix in (".c", ".h")}
    assert names == set(WARNINGS)


@pytest.fixture(scope="module", params=COMPILERS)
def compiler(request):
    path = shutil.which(request.param)
    if path is None and os.environ.get("CI"):
        pytest.fail(f"CI without {request.param}: the generated C is checked with both GCC and Clang")
    if path is None:
        pytest.skip(f"{request.param} not installed")
    return path


@pytest.mark.parametrize("name", sorted(WARNINGS) + sorted(p.name for p in SHIPPED))
def test_generated_file_compiles_without_warnings(compiler, name, tmp_path):
    """At -O2 (some of GCC's warnings need the optimiser's analysis), -c, every warning an error."""
    shipped = {p.name: p for p in SHIPPED}
    source = shipped.get(name, GENERATED / name)
    if source.suffix == ".h":
        source = tmp_path / "include.c"
        source.write_text(f'#include "{name}"\n')
    command = [
        compiler,
        C_STANDARD,
        "-O2",
        *(SHIPPED[shipped[name]] if name in shipped else WARNINGS[name]),
        f"-I{GENERATED}",
        "-c",
        str(source),
        "-o",
        str(tmp_path / "x.o"),
    ]
    result = subprocess.run(command, capture_output=True, text=True, timeout=600)
    assert result.returncode == 0 and "warning" not in result.stderr, " ".join(command) + "\n" + result.stderr


def test_warning_sets_nest():
    """The firmware is held to everything the simulation file is, the single precision to more."""
    assert set(STRICT_WARNINGS) < set(EMBEDDED_WARNINGS) < set(SINGLE_WARNINGS)
    assert {"-Wconversion", "-Wshadow", "-Werror", "-Wextra"} <= set(STRICT_WARNINGS)
    assert "-Wdouble-promotion" in SINGLE_WARNINGS
