"""The embedded C API beside CasADi's entry points, the example program, and the generated file set.

``smcimm_embedded.h/.c``: typed state structs, ``*_init`` and ``*_step`` on plain doubles; C99, no heap,
no mutable global state, only ``<math.h>``. The ``.c`` file is one translation unit that includes
CasADi's ``smcimm_step.c`` with its entry points made ``static`` (``CASADI_SYMBOL_EXPORT``) and its
internal symbols renamed (``CODEGEN_PREFIX``): the file exports only the ``smcimm_*`` API, links beside
a separately compiled ``smcimm_step.c`` without clashes, and the compiler inlines the step into the API
function, where the argument arrays are known and CasADi's per-element null-pointer tests on them fold
away. CasADi 3.8.2 has no
CodeGenerator option that drops the unused ``iw``, ``w`` and ``mem`` parameters of its entry points
(``-Wextra`` reports them), and the static entry points this TU does not call are unused, so that
include is wrapped in ``#pragma GCC diagnostic ignored "-Wunused-parameter"`` and
``"-Wunused-function"`` (scoped push/pop); everything else of CasADi's file, and all of ours, compiles
with ``-std=c99 -Wall -Wextra -Wpedantic -Werror``.
"""

from __future__ import annotations

from codegen import cgen
from codegen import controller as ctl
from codegen.emit import banner
from codegen.ctemplate import render
from codegen.example import example_text

#: Largest accepted z_limit (the numpy reference's ``smcimm.reference.smc.MAX_Z_LIMIT``, not imported:
#: the two implementations are independent; tests/test_robustness.py checks they agree).
MAX_Z_LIMIT = 1e10

__all__ = ["EMBEDDED_HEADER", "EMBEDDED_SOURCE", "EXAMPLE_SOURCE", "embedded_header", "embedded_source",
           "example_source", "generated_files", "controller_outputs"]

EMBEDDED_HEADER = "smcimm_embedded.h"
EMBEDDED_SOURCE = "smcimm_embedded.c"
EXAMPLE_SOURCE = "example_main.c"

def embedded_header(model: ctl.ControllerModel, sample_time: float) -> str:
    """Text of ``smcimm_embedded.h`` (without banner)."""
    return render("smcimm_embedded.h", r=model.n_modes, nt=ctl.tuning_size(model.n_modes), T=repr(sample_time),
                  modes=", ".join(model.mode_names))


def embedded_source(model: ctl.ControllerModel) -> str:
    """Text of ``smcimm_embedded.c`` (without banner)."""
    return render("smcimm_embedded.c", private_include=cgen.private_step_include("smcimm_embedded_"),
                  max_z_limit=repr(MAX_Z_LIMIT), z_limit_index=ctl.tuning_layout(model.n_modes)["z_limit"].start)


def example_source() -> str:
    """Text of ``example_main.c`` (without banner)."""
    return example_text()


def generated_files(model: ctl.ControllerModel, source_hash: str, sample_time: float) -> dict[str, bytes]:
    """Every controller file of ``generated/``: name -> exact bytes, each with the DO-NOT-EDIT banner.

    Parameters
    ----------
    model : ControllerModel
    source_hash : str
    sample_time : float
        T [s] (documentation in the header).

    Returns
    -------
    dict of str -> bytes
    """
    texts = {f"{name}": text for name, text in cgen.casadi_sources(model).items()}
    texts[f"{cgen.ROLLOUT_FILE}.c"] = cgen.rollout_source(model)
    texts[EMBEDDED_HEADER] = embedded_header(model, sample_time)
    texts[EMBEDDED_SOURCE] = embedded_source(model)
    texts[EXAMPLE_SOURCE] = example_source()
    head = banner(source_hash)
    return {name: (head + text).encode("utf-8") for name, text in sorted(texts.items())}


def controller_outputs(document: dict, source_hash: str) -> dict[str, bytes]:
    """Generated controller files for ``generated/`` (called by ``codegen.generate.build_outputs``).

    Parameters
    ----------
    document : dict
        Content of ``eha_matrices.json``.
    source_hash : str
        ``sha256:...`` for the banners.

    Returns
    -------
    dict of str -> bytes
    """
    return generated_files(ctl.ControllerModel.from_document(document), source_hash,
                           float(document["sample_time"]))
