"""Text of the generated model-matrix files (JSON contract and C99 header), built in memory."""

from __future__ import annotations

import json

import numpy as np

from codegen.design.certificate import bound_coverage
from codegen.design.linearise import LinearModels
from codegen.emit.tree import banner, banner_line
from model.parameters import ParameterSet

__all__ = ["matrices_document", "render_json", "render_header"]


def matrices_document(parameters: ParameterSet, models: LinearModels, source_hash: str) -> dict:
    """The content of ``eha_matrices.json`` as a plain dictionary (the contract other tools read)."""

    def column(g: np.ndarray) -> list[list[float]]:
        return [[float(v)] for v in g]

    return {
        "_do_not_edit": banner_line(source_hash),
        "sample_time": parameters.sample_time,
        "state": [v.name for v in parameters.states],
        "state_units": [v.unit for v in parameters.states],
        "input": parameters.input.name,
        "input_unit": parameters.input.unit,
        "modes": [
            {
                "name": name,
                "F": models.F[i].tolist(),
                "G": column(models.G[i]),
                "coulomb_bound": float(models.coulomb_bounds[i]),
                "multipliers": dict(parameters.modes[i][1]),
            }
            for i, name in enumerate(models.mode_names)
        ],
        "F_tilde_max": models.F_tilde_max.tolist(),
        "G_tilde_max": column(models.G_tilde_max),
        "F_tilde_max_rule": {
            "rule": parameters.bound_rule,
            "mode": parameters.bound_mode,
            "factor": parameters.bound_factor,
        },
        "sliding_surface": list(parameters.sliding_surface),
        "coulomb_bound": float(models.coulomb_bounds[0]),
        # Whether F_tilde_max, G_tilde_max cover each mode's deviation from the nominal model
        # (docs/stability.md).
        "bound_coverage": bound_coverage(models),
        "stroke": parameters.physical["stroke"],
        "source_hash": source_hash,
    }


def render_json(document: dict) -> bytes:
    """Deterministic JSON text (fixed key order, shortest round-trip floats, trailing newline)."""
    return (json.dumps(document, indent=2) + "\n").encode("utf-8")


def _c_array(name: str, values: np.ndarray) -> str:
    dims = "".join(f"[{n}]" for n in values.shape)

    def body(a: np.ndarray) -> str:
        if a.ndim == 1:
            return "{" + ", ".join(repr(float(v)) for v in a) + "}"
        return "{" + ", ".join(body(b) for b in a) + "}"

    return f"static const double {name}{dims} = {body(values)};\n"


def _variables(names: list[str], units: list[str]) -> str:
    """``position [m], velocity [m/s]``: names with their units, as the header's comment lists them."""
    return ", ".join(f"{name} [{unit}]" for name, unit in zip(names, units))


def render_header(document: dict) -> bytes:
    """``eha_matrices.h``: the same constants as C99 ``static const double`` arrays."""
    modes = document["modes"]
    F = np.array([m["F"] for m in modes])
    G = np.array([[row[0] for row in m["G"]] for m in modes])
    lines = [
        banner(document["source_hash"]),
        "#ifndef SMCIMM_EHA_MATRICES_H\n#define SMCIMM_EHA_MATRICES_H\n\n",
        "/* Per-mode linearised EHA models x[k+1] = F x[k] + G u[k], paper (5.4)-(5.9). */\n",
        f"/* State: {_variables(document['state'], document['state_units'])}; "
        f"input: {_variables([document['input']], [document['input_unit']])}. */\n\n",
        f"#define EHA_N_MODES {len(modes)}\n#define EHA_N_STATES 3\n",
        "".join(f"#define EHA_MODE_{m['name'].upper()} {i}\n" for i, m in enumerate(modes)),
        f'#define EHA_SOURCE_HASH "{document["source_hash"]}"\n\n',
        f"static const double EHA_SAMPLE_TIME = {document['sample_time']!r}; /* s */\n",
        f"static const double EHA_COULOMB_BOUND = {document['coulomb_bound']!r}; /* m/s^2 */\n",
        f"static const double EHA_STROKE = {document['stroke']!r}; /* m */\n",
        _c_array("EHA_F", F),
        _c_array("EHA_G", G),
        _c_array("EHA_F_TILDE_MAX", np.array(document["F_tilde_max"])),
        _c_array("EHA_G_TILDE_MAX", np.array([r[0] for r in document["G_tilde_max"]])),
        _c_array("EHA_SLIDING_SURFACE", np.array(document["sliding_surface"])),
        # Referencing every constant from an unused static inline function keeps gcc's
        # -Wunused-const-variable quiet in translation units that use only some of them.
        "\nstatic inline const double *eha_matrices_all_(void)\n{\n",
        "    (void)EHA_F; (void)EHA_G; (void)EHA_F_TILDE_MAX; (void)EHA_G_TILDE_MAX;\n",
        "    (void)EHA_SLIDING_SURFACE; (void)EHA_COULOMB_BOUND; (void)EHA_STROKE;\n",
        "    return &EHA_SAMPLE_TIME;\n}\n",
        "\n#endif /* SMCIMM_EHA_MATRICES_H */\n",
    ]
    return "".join(lines).encode("utf-8")
