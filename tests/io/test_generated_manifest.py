"""The manifest of generated/: what the runtime reads agrees with the generator, and the default tuning
has one source (model/eha/scenarios/paper.toml) for the manifest, the runtime and the embedded C."""

from __future__ import annotations

import json
import re

import numpy as np
import pytest
import tomllib

from codegen.cli import main
from codegen.design import closed_loop_graph as cl
from codegen.design import controller_graph as ctl
from codegen.design import tuning
from codegen.emit import casadi_c as cgen
from codegen.emit.firmware_api import MAX_Z_LIMIT
from codegen.emit.precision import SINGLE
from codegen.emit.tree import write_tree
from codegen.generate import build_outputs
from model import load_parameters
from smcimm.io.generated_manifest import load_manifest
from smcimm.sim.compiled import Tuning
from smcimm.sim.scenario import DEFAULT_SCENARIO_FILE, parse_scenario
from smcimm.sim.simulate import controller_setup
from tests.conftest import model_scenario, scenario_data


def test_layouts_are_the_generators():
    manifest = load_manifest()
    r = manifest.n_modes
    assert manifest.tuning_layout == ctl.tuning_layout(r) and manifest.tuning_size == ctl.tuning_size(r)
    assert manifest.state_layout("smc_imm") == cl.imm_state_slices(r)
    assert manifest.state_layout("smc") == cl.smc_state_slices()
    for controller in cl.CONTROLLERS:
        assert manifest.state_size(controller) == cl.state_size(controller, r)
        assert manifest.output_rows(controller) == cl.output_rows(controller, r)
        assert all(
            manifest.rollout_name(controller, n) == cgen.rollout_name(controller, n)
            for n in cgen.ROLLOUT_CHUNKS
        )
    assert manifest.chunks == cgen.ROLLOUT_CHUNKS and manifest.max_z_limit == MAX_Z_LIMIT
    assert manifest.covariance_upper == cl.UPPER and manifest.plant_coefficients == cl.N_COEFFICIENTS


def test_default_tuning_has_one_source():
    """paper.toml's [controller] and [imm] values are the manifest's defaults, Tuning()'s vector (the
    paper scenario's), and the values the embedded C's smcimm_default_tuning assigns."""
    data = tomllib.loads(DEFAULT_SCENARIO_FILE.read_text(encoding="utf-8"))
    controller, imm = data["controller"], data["imm"]
    manifest = load_manifest()
    defaults = manifest.default_tuning
    assert (defaults["epsilon"], defaults["u_max"], defaults["z_limit"], defaults["mu_floor"]) == (
        controller["epsilon"],
        controller["u_max_rad_s"],
        controller["z_limit"],
        imm["mu_floor"],
    )
    # the transition as the scenario loader sizes it from the generated modes (the same function);
    # model_scenario: paper.toml with its schedule adapted to the generated modes, its prior as written
    transition = model_scenario().imm.transition.tolist()
    assert defaults["v_max"] == controller["v_max"] and defaults["transition"] == transition
    assert (
        defaults["Q"] == imm["process_noise_covariance"]
        and defaults["R"] == imm["measurement_noise_covariance"]
    )
    assert defaults["use_estimate"] == (controller["input"] == "estimate")
    paper = Tuning.from_setup(controller_setup(model_scenario())).vector(manifest)
    assert np.array_equal(Tuning().vector(manifest), paper)
    layout = manifest.tuning_layout
    # smcimm_tuning's field order: epsilon, u_max, v_max[3], mu_floor, use_estimate, z_limit, transition, Q, R
    order = ["epsilon", "u_max", "v_max", "mu_floor", "use_estimate", "z_limit", "transition", "Q", "R"]
    assert _initialiser(manifest, "smcimm_embedded.c") == [
        float(v) for name in order for v in paper[layout[name]]
    ]


def _initialiser(manifest, name: str) -> list[float]:
    """The values ``*_default_tuning`` of the generated file ``name`` assigns, in its order."""
    source = (manifest.directory / name).read_text(encoding="utf-8")
    body = re.search(r"_default_tuning\(smcimm\w*_tuning \*t\) \{\n(.*?)\n\}", source, re.S).group(1)
    return [float(v.rstrip("f")) for v in re.findall(r"t->\w+(?:\[\d+\])* = ([^;]+);", body)]


def test_single_precision_defaults_are_the_same_values_as_floats_with_its_own_z_limit():
    """smcimm_f32_default_tuning: paper.toml's values rounded to float, but z_limit capped at the single
    API's largest accepted value (5e2 < the scenario's 1e6); the manifest records both APIs' bounds."""
    manifest = load_manifest()
    layout = manifest.tuning_layout
    paper = Tuning().vector(manifest)
    order = ["epsilon", "u_max", "v_max", "mu_floor", "use_estimate", "z_limit", "transition", "Q", "R"]
    expected = [float(v) for name in order for v in paper[layout[name]]]
    z_index = sum(layout[name].stop - layout[name].start for name in order[: order.index("z_limit")])
    expected[z_index] = SINGLE.max_z_limit
    assert SINGLE.max_z_limit < manifest.default_tuning["z_limit"]
    floats = _initialiser(manifest, "smcimm_embedded_f32.c")
    assert np.array_equal(np.float32(floats), np.float32(expected))
    embedded = manifest.document["embedded"]
    assert embedded["single"]["max_z_limit"] == embedded["single"]["default_z_limit"] == SINGLE.max_z_limit
    assert embedded["double"]["default_z_limit"] == manifest.default_tuning["z_limit"]
    assert embedded["double"]["max_z_limit"] == manifest.max_z_limit


def test_default_transition_is_sized_from_the_modes(tmp_path):
    """paper.toml's ``{ stay = p }`` serves any r: p on the diagonal, the rest of each row spread evenly
    ([[1.0]] for one mode), the paper's 0.0005 exactly for three; a written-out matrix of another size
    gives its one stay probability, and is refused without one; a per-mode table gives each row its
    mode's stay probability, and must name every mode and only modes of the plant."""
    from codegen.design.tuning import (
        DEFAULT_TUNING_FILE,
        TuningDefaultsError,
        default_transition,
        default_tuning,
    )

    stay = tomllib.loads(DEFAULT_TUNING_FILE.read_text(encoding="utf-8"))["imm"]["transition"]["stay"]
    assert default_tuning(1)["transition"] == [[1.0]]
    assert default_tuning(3)["transition"] == [
        [stay if i == j else 0.0005 for j in range(3)] for i in range(3)
    ]
    for r in (2, 4, 8):
        Pi = np.array(default_tuning(r)["transition"])
        assert Pi.shape == (r, r) and np.all(np.diag(Pi) == stay)
        np.testing.assert_allclose(Pi.sum(axis=1), 1.0, rtol=0, atol=4 * r * np.finfo(float).eps)
        # the decimal (1 - p) / (r - 1): the binary 1 - p carries up to eps / (1 - p) relative error
        np.testing.assert_allclose(
            Pi[~np.eye(r, dtype=bool)], (1.0 - stay) / (r - 1), rtol=2 * np.finfo(float).eps / (1 - stay)
        )
    written = [[0.9, 0.05, 0.05], [0.05, 0.9, 0.05], [0.05, 0.05, 0.9]]
    assert default_transition(3, written) == written
    assert default_transition(2, written) == [[0.9, 0.1], [0.1, 0.9]]
    assert default_transition(4, {"stay": 0.9})[0] == [0.9, *[0.1 / 3] * 3]
    with pytest.raises(TuningDefaultsError, match="imm.transition"):
        default_transition(3, [[0.9, 0.1], [0.2, 0.8]], tmp_path / "s.toml")
    with pytest.raises(TuningDefaultsError, match=r"key 'imm.transition.stay': expected a probability"):
        default_transition(3, {"stay": 1.5}, tmp_path / "s.toml")
    names = ("normal", "friction", "leakage")
    per_mode = {"stay": {"normal": 0.999, "friction": 0.998, "leakage": 0.9}}
    assert default_transition(names, per_mode) == [
        [0.999, 0.0005, 0.0005],
        [0.001, 0.998, 0.001],
        [0.05, 0.05, 0.9],
    ]
    with pytest.raises(TuningDefaultsError, match=r"key 'imm.transition.stay.friciton': .*did you mean"):
        default_transition(names, {"stay": {**per_mode["stay"], "friciton": 0.9}}, tmp_path / "s.toml")
    with pytest.raises(TuningDefaultsError, match=r"key 'imm.transition.stay.leakage': expected a stay"):
        default_transition(names, {"stay": {"normal": 0.9, "friction": 0.9}}, tmp_path / "s.toml")
    with pytest.raises(TuningDefaultsError, match=r"key 'imm.transition.stay.normal': expected a prob"):
        default_transition(names, {"stay": {**per_mode["stay"], "normal": 0.0}}, tmp_path / "s.toml")
    with pytest.raises(ValueError, match="mode names"):  # a count cannot resolve the table's names
        default_transition(3, per_mode)


def test_a_per_mode_stay_table_is_one_source_too(tmp_path, monkeypatch):
    """paper.toml's transition as ``{ stay = { MODE = p_i } }`` (a temporary copy, one p_i per mode of
    the model): the generator accepts it, and the manifest's default, the scenario loader's matrix
    and the embedded C's smcimm_default_tuning are the same bits (row i: p_i, then (1 - p_i) / (r - 1))."""
    names = load_parameters().mode_names
    stays = {name: [0.999, 0.998, 0.9995, 0.99][j % 4] for j, name in enumerate(names)}
    table = ", ".join(f"{name} = {p!r}" for name, p in stays.items())
    text, count = re.subn(
        r"^transition\s*=.*$",
        f"transition = {{ stay = {{ {table} }} }}",
        tuning.DEFAULT_TUNING_FILE.read_text(encoding="utf-8"),
        flags=re.M,
    )
    assert count == 1
    copy = tmp_path / "paper.toml"
    copy.write_text(text, encoding="utf-8")
    monkeypatch.setattr(tuning, "DEFAULT_TUNING_FILE", copy)
    files, _, _ = build_outputs(load_parameters())
    write_tree(files, tmp_path / "gen")
    manifest = load_manifest(tmp_path / "gen")
    data = scenario_data()
    data["imm"]["transition"] = tomllib.loads(text)["imm"]["transition"]
    transition = parse_scenario(data, copy).imm.transition
    assert manifest.default_tuning["transition"] == transition.tolist()
    # one mode: nowhere to switch to, the matrix is [[1]] whatever the stay (model.mode_prior)
    expected = list(stays.values()) if len(names) > 1 else [1.0]
    assert [transition[j, j] for j in range(len(names))] == expected
    layout = manifest.tuning_layout
    vector = Tuning.from_setup(controller_setup(parse_scenario(data, copy))).vector(manifest)
    order = ["epsilon", "u_max", "v_max", "mu_floor", "use_estimate", "z_limit", "transition", "Q", "R"]
    assert _initialiser(manifest, "smcimm_embedded.c") == [
        float(v) for name in order for v in vector[layout[name]]
    ]
    assert np.array_equal(vector[layout["transition"]], transition.ravel())


def test_the_plant_block_is_the_matrices_contract():
    """The manifest's measurement H (names, units) and sliding surface C are eha_matrices.json's, read
    as frozen records; the committed tree's C is given in the file, so it has no design record."""
    manifest = load_manifest()
    document = json.loads((manifest.directory / "eha_matrices.json").read_text(encoding="utf-8"))
    assert [list(row) for row in manifest.measurement.H] == document["H"]
    assert list(manifest.measurement.names) == document["measurement"]
    assert list(manifest.measurement.units) == document["measurement_units"]
    assert list(manifest.sliding_surface.C) == document["sliding_surface"]
    assert manifest.sliding_surface.design is None and "sliding_surface_design" not in document


@pytest.mark.parametrize(
    "stay, key",
    [
        ("1.5", "imm.transition.stay"),
        ("0.0", "imm.transition.stay"),
        ("{ NAMES, no_such_mode = 0.9 }", "imm.transition.stay.no_such_mode"),
        ("{ FIRST = 0.9 }", "imm.transition.stay.SECOND"),
        ("{ NAMES, FIRST = 1.5 }", "imm.transition.stay.FIRST"),
    ],
)
def test_a_bad_stay_in_the_tuning_file_is_a_one_line_error_of_the_generator(
    stay, key, tmp_path, monkeypatch, capsys
):
    """paper.toml's transition (a temporary copy) with a stay probability outside (0, 1], a per-mode
    table naming a mode the plant does not have or missing one of its modes: `python -m codegen` exits 2
    with one line naming the file and key, and writes nothing."""
    names = load_parameters().mode_names
    if len(names) < 2 and "SECOND" in key:
        pytest.skip("one mode: no second mode to leave out")
    first, second = names[0], names[min(1, len(names) - 1)]
    every = ", ".join(f"{name} = 0.999" for name in names[1:])
    value = stay.replace("NAMES, FIRST", every + ", " + first if every else first)
    value = value.replace("NAMES", ", ".join(f"{name} = 0.999" for name in names)).replace("FIRST", first)
    key = key.replace("FIRST", first).replace("SECOND", second)
    text, count = re.subn(
        r"^transition\s*=.*$",
        f"transition = {{ stay = {value} }}",
        tuning.DEFAULT_TUNING_FILE.read_text(encoding="utf-8"),
        flags=re.M,
    )
    assert count == 1
    copy = tmp_path / "paper.toml"
    copy.write_text(text, encoding="utf-8")
    monkeypatch.setattr(tuning, "DEFAULT_TUNING_FILE", copy)
    assert main(["--out", str(tmp_path / "gen"), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and str(copy) in err and f"key '{key}'" in err and "expected" in err, err
    assert not (tmp_path / "gen").exists()
