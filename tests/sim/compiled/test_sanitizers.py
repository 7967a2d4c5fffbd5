"""``SMCIMM_SANITIZE=1`` (the sanitized run of ``.ci/run``): every compile of the toolchain adds the
sanitizers, a sanitized program aborts at its first report, and so does a sanitized library loaded by
ctypes into Python (UBSan; ASan is for executables only: smcimm.sim.compiled.toolchain)."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys

import pytest

from smcimm.sim.compiled.toolchain import SANITIZE_VARIABLE, CompileSettings, compile_c, sanitizer_flags

pytestmark = pytest.mark.skipif(shutil.which("gcc") is None, reason="no gcc")

#: Reads a freed heap array (ASan) or overflows a signed int (UBSan), as the argument count says.
_PROGRAM = r"""
#include <stdlib.h>
int main(int argc, char **argv) {
  int *a = malloc(4 * sizeof(int));
  int big = 2147483647 - 1 + (argc > 2);
  int k;
  (void)argv;
  if (a == NULL) return 3;
  for (k = 0; k < 4; k++) a[k] = k;
  free(a);
  k = argc == 2 ? a[1] : big + argc - 1;
  return k == 12345;
}
"""
_LIBRARY = "int smcimm_test_add(int a, int b);\nint smcimm_test_add(int a, int b) { return a + b; }\n"


@pytest.fixture
def sanitized(monkeypatch):
    monkeypatch.setenv(SANITIZE_VARIABLE, "1")
    monkeypatch.setenv("CC", "gcc")


def test_sanitizer_flags_follow_the_environment(monkeypatch):
    for unset in ("", "0"):
        monkeypatch.setenv(SANITIZE_VARIABLE, unset)
        assert sanitizer_flags() == sanitizer_flags(shared=True) == ()
        assert CompileSettings().flags == ("-O2",)
    monkeypatch.setenv(SANITIZE_VARIABLE, "1")
    assert "-fsanitize=address,undefined" in sanitizer_flags()
    assert "-fsanitize=undefined" in sanitizer_flags(shared=True)
    assert all("address" not in f for f in sanitizer_flags(shared=True))
    assert {"-fno-sanitize-recover=all"} <= set(sanitizer_flags()) & set(sanitizer_flags(shared=True))
    # A sanitized library has a path of its own (the flags enter the library's digest).
    assert CompileSettings().flags == ("-O2", *sanitizer_flags(shared=True))


@pytest.mark.parametrize("argc, report", [(2, "AddressSanitizer"), (3, "runtime error")])
def test_a_sanitized_program_aborts_at_its_first_report(sanitized, tmp_path, argc, report):
    (tmp_path / "bad.c").write_text(_PROGRAM)
    exe = compile_c([tmp_path / "bad.c"], tmp_path / "bad", flags=["-std=c99"])
    result = subprocess.run(
        [str(exe), *["x"] * (argc - 1)], capture_output=True, text=True, timeout=60, env=os.environ
    )
    assert result.returncode != 0 and report in result.stderr, result.stderr


def test_a_sanitized_library_aborts_python_at_its_first_report(sanitized, tmp_path):
    (tmp_path / "lib.c").write_text(_LIBRARY)
    library = compile_c([tmp_path / "lib.c"], tmp_path / "libadd.so", shared=True, flags=["-std=c99"])
    script = (
        "import ctypes, sys\n"
        f"lib = ctypes.CDLL({str(library)!r})\n"
        "assert lib.smcimm_test_add(2, 3) == 5\n"
        "print('loaded', flush=True)\n"
        "lib.smcimm_test_add(2147483647, 1)\n"
    )
    result = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=60)
    assert result.stdout == "loaded\n" and result.returncode != 0, result.stderr
    assert "runtime error: signed integer overflow" in result.stderr
