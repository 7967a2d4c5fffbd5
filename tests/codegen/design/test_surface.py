"""The sliding surface designed from poles (codegen.design.surface): the sliding dynamics get the poles
asked for, the EHA's C of (5.8) comes back from its own poles, and a file giving poles instead of C
generates that C."""

from __future__ import annotations

import json
import re

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from codegen.cli import main
from codegen.design.surface import (
    SurfaceDesignError,
    design_surface,
    regular_form,
    sliding_eigenvalues,
)
from model.errors import ParameterError
from model.parameters import load_parameters
from smcimm.io.generated_manifest import load_manifest
from smcimm.io.matrices import load_matrices

EPS = float(np.finfo(float).eps)


def _poles_of(F: np.ndarray, G: np.ndarray, C: np.ndarray, T: float) -> np.ndarray:
    """The continuous-time poles [rad/s] whose forward-Euler images are the sliding dynamics'
    eigenvalues of C on (F, G)."""
    return (sliding_eigenvalues(F, G, C) - 1.0) / T


def test_the_given_surface_comes_back_from_its_own_poles():
    """Design from the poles of the committed C's sliding dynamics (on the nominal mode): the same C.
    Tolerance: a double pole (the EHA's -50 rad/s twice) is found by eig only to ~sqrt(eps) relative,
    1.5e-8 of 0.995, i.e. 1.5e-4 rad/s after the division by T; C's entries then follow to ~1e-7
    relative (the characteristic polynomial's coefficients move by the product of the pole errors)."""
    m = load_matrices()
    poles = _poles_of(m.F[0], m.G[0], m.sliding_surface, m.sample_time)
    poles = np.where(np.abs(poles.imag) < 1e-3, poles.real, poles)  # a double real pole, not a pair
    design = design_surface(m.F[0], m.G[0], m.sample_time, poles)
    C = m.sliding_surface * (float(np.linalg.norm(m.G[0])) / float(m.sliding_surface @ m.G[0]))
    np.testing.assert_allclose(design.sliding_surface, C, rtol=1e-7)


def test_the_papers_surface_is_the_double_pole_at_minus_50():
    """C = [2500, 100, 1] of (5.8) is s^2 + 100 s + 2500 = (s + 50)^2: designing for -50, -50 rad/s on
    any EHA (its first two rows are kinematics, whatever the parameters) gives it to 12 digits
    (the design's rounding)."""
    m = load_matrices()
    design = design_surface(m.F[0], m.G[0], m.sample_time, [-50.0, -50.0])
    assert design.method == "acker"  # a repeated pole: place refuses it for one input
    np.testing.assert_allclose(design.sliding_surface, [2500.0, 100.0, 1.0], rtol=1e-12)
    # the eigenvalues of the discrete sliding dynamics: 1 + T p, to the sqrt(eps) of a double root
    z = sliding_eigenvalues(m.F[0], m.G[0], design.sliding_surface)
    np.testing.assert_allclose(z, 1.0 - 50.0 * m.sample_time, rtol=0, atol=1e-7)


@st.composite
def _plants(draw):
    """A random n-state forward-Euler plant (stable or not) and n - 1 distinct stable poles, some of
    them complex pairs."""
    n = draw(st.integers(2, 6))
    seed = draw(st.integers(0, 2**32 - 1))
    rng = np.random.default_rng(seed)
    T = 1e-2
    A = rng.normal(scale=10.0, size=(n, n))
    B = rng.normal(size=n)
    poles: list[complex] = []
    while len(poles) < n - 1:
        re = -rng.uniform(2.0, 60.0)
        if len(poles) <= n - 3 and rng.random() < 0.4:
            im = rng.uniform(1.0, 30.0)
            poles += [complex(re, im), complex(re, -im)]
        else:
            poles.append(re)
    return np.eye(n) + T * A, T * B, T, poles


@settings(max_examples=60, deadline=None)
@given(plant=_plants())
def test_the_sliding_dynamics_have_the_requested_poles(plant):
    """For random plants: each requested pole p is an eigenvalue of the designed sliding dynamics
    S = A11 - A12 M (the regular form of (F - I) / T, G / T with M read back from C) to a backward
    error of 1e-9 of the matrix's scale: sigma_min(S - p I) <= 1e-9 (|A11| + |A12| |M|), which the
    placement's rounding and C's 12-digit rounding (1e-12 relative) meet with margin however the poles
    cluster. The eigenvalues of the discrete sliding dynamics (sliding_eigenvalues) are then 1 + T p
    only to a forward error of condition x backward error, and random non-normal S have eigenvalue
    condition numbers past 1e6: 1e-2 in z, a check against gross errors where the poles are 0.1 apart
    (the accurate comparison is the EHA's, test_the_papers_surface_is_the_double_pole_at_minus_50).
    C G = |G|."""
    F, G, T, poles = plant
    design = design_surface(F, G, T, poles)
    assert design.method == "place"
    C = design.sliding_surface
    # C is rounded to 12 digits: C G = |G| to 1e-11 of the sum of the magnitudes of its terms
    assert abs(float(C @ G) - float(np.linalg.norm(G))) <= 1e-11 * float(np.abs(C) @ np.abs(G))
    n = F.shape[0]
    A, B = (F - np.eye(n)) / T, G / T
    Tr = regular_form(B)
    Ar, Cr = Tr @ A @ Tr.T, C @ Tr.T
    M = Cr[: n - 1] / Cr[n - 1]
    A11, A12 = Ar[: n - 1, : n - 1], Ar[: n - 1, n - 1]
    S = A11 - np.outer(A12, M)
    scale = np.linalg.norm(A11, 2) + np.linalg.norm(A12) * np.linalg.norm(M)
    for pole in poles:
        smallest = np.linalg.svd(S - pole * np.eye(n - 1), compute_uv=False)[-1]
        assert smallest <= 1e-9 * scale, (pole, smallest, scale)
    z = np.sort_complex(sliding_eigenvalues(F, G, C))
    expected = np.sort_complex(1.0 + T * np.array(poles, dtype=complex))
    if len(expected) == 1 or np.min(np.abs(np.diff(expected))) >= 1e-1:
        np.testing.assert_allclose(z, expected, rtol=0, atol=1e-2)


def test_regular_form_puts_the_input_on_the_last_axis():
    rng = np.random.default_rng(3)
    for n in (2, 3, 5, 8):
        G = rng.normal(size=n)
        Tr = regular_form(G)
        np.testing.assert_allclose(Tr @ Tr.T, np.eye(n), atol=10 * EPS)
        expected = np.zeros(n)
        expected[-1] = np.linalg.norm(G)
        np.testing.assert_allclose(Tr @ G, expected, atol=10 * EPS * np.linalg.norm(G))
    np.testing.assert_array_equal(regular_form(np.array([0.0, 0.0, 0.5])), np.eye(3))


def test_poles_that_cannot_be_placed_are_refused():
    F = np.eye(3) + 1e-2 * np.diag([1.0, 2.0, 3.0])  # x1 and x2 not reached from the input on x3
    G = np.array([0.0, 0.0, 1e-2])
    with pytest.raises(SurfaceDesignError, match="not controllable"):
        design_surface(F, G, 1e-2, [-5.0, -6.0])
    with pytest.raises(SurfaceDesignError, match="2 poles"):
        design_surface(F, G, 1e-2, [-5.0])


def _controller(text: str, lines: str) -> str:
    """The parameter file ``text`` with its ``sliding_surface`` line replaced by ``lines``."""
    new, count = re.subn(r"^sliding_surface\s*=.*$", lines, text, flags=re.M)
    assert count == 1
    return new


def _poles_file(text: str, poles: str) -> str:
    return _controller(text, f"sliding_poles_rad_s = {poles}")


def test_a_file_with_poles_generates_the_designed_surface(tmp_path, default_params_text, write_params):
    """``sliding_poles_rad_s = [-50.0, -50.0]``: eha_matrices.json holds the designed C (the paper's)
    and the design (poles, their forward-Euler images, method), and so does the manifest the runtime
    reads (its ``plant`` block, read as ``Manifest.sliding_surface``); a given C writes no design."""
    params = write_params(_poles_file(default_params_text, "[-50.0, -50.0]"))
    assert load_parameters(params).sliding_surface is None
    assert main(["--params", str(params), "--out", str(tmp_path / "gen"), "--quiet"]) == 0
    document = json.loads((tmp_path / "gen" / "eha_matrices.json").read_text())
    np.testing.assert_allclose(document["sliding_surface"], [2500.0, 100.0, 1.0], rtol=1e-12)
    design = document["sliding_surface_design"]
    assert design["poles_rad_s"] == [[-50.0, 0.0], [-50.0, 0.0]]
    T = document["sample_time"]
    assert design["discrete_poles"] == [[1.0 - 50.0 * T, 0.0]] * 2 and "acker" in design["method"]
    assert "sliding_surface_design" not in json.loads(load_matrices_text())
    surface = load_manifest(tmp_path / "gen").sliding_surface
    assert list(surface.C) == document["sliding_surface"]  # the same bits as the matrices contract
    assert surface.design is not None and surface.design.method == design["method"]
    assert surface.design.poles_rad_s == (-50.0 + 0j, -50.0 + 0j)
    assert surface.design.discrete_poles == (complex(1.0 - 50.0 * T, 0.0),) * 2
    assert load_manifest().sliding_surface.design is None  # the committed tree: C given in the file


def load_matrices_text() -> str:
    from smcimm.io.matrices import DEFAULT_MATRICES_FILE

    return DEFAULT_MATRICES_FILE.read_text()


@pytest.mark.slow  # a generation from a temp copy, about 2.5 s (the real pair's stays quick)
def test_a_complex_pair_is_written_as_re_im(tmp_path, default_params_text, write_params):
    params = write_params(_poles_file(default_params_text, "[{ re = -40.0, im = 30.0 }]"))
    assert load_parameters(params).sliding_poles == (complex(-40, 30), complex(-40, -30))
    assert main(["--params", str(params), "--out", str(tmp_path / "gen"), "--quiet"]) == 0
    document = json.loads((tmp_path / "gen" / "eha_matrices.json").read_text())
    # (s + 40)^2 + 30^2 = s^2 + 80 s + 2500
    np.testing.assert_allclose(document["sliding_surface"], [2500.0, 80.0, 1.0], rtol=1e-12)
    surface = load_manifest(tmp_path / "gen").sliding_surface
    assert list(surface.C) == document["sliding_surface"]
    assert surface.design.poles_rad_s == (complex(-40, 30), complex(-40, -30))


@pytest.mark.parametrize(
    "controller, key",
    [
        ("sliding_poles_rad_s = [-50.0]", "controller.sliding_poles_rad_s"),
        ("sliding_poles_rad_s = [-50.0, 50.0]", "controller.sliding_poles_rad_s[1]"),
        ("sliding_poles_rad_s = [-50.0, -3.0e4]", "controller.sliding_poles_rad_s[1]"),
        ("sliding_poles_rad_s = [{ re = -40.0, im = 0.0 }]", "controller.sliding_poles_rad_s[0].im"),
        ("sliding_poles_rad_s = [{ re = -40.0 }]", "controller.sliding_poles_rad_s[0].im"),
        ('sliding_poles_rad_s = ["fast", -50.0]', "controller.sliding_poles_rad_s[0]"),
        ("sliding_poles_rad_s = -50.0", "controller.sliding_poles_rad_s"),
        ("sliding_surface = [2500.0, 100.0, 1.0]\nsliding_poles_rad_s = [-50.0, -50.0]", "controller"),
        ("", "controller"),
    ],
)
def test_bad_poles_are_one_line_errors(default_params_text, write_params, controller, key, tmp_path, capsys):
    params = write_params(_controller(default_params_text, controller))
    with pytest.raises(ParameterError) as info:
        load_parameters(params)
    assert info.value.key == key and "\n" not in str(info.value)
    assert main(["--params", str(params), "--out", str(tmp_path / "gen")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and f"key '{key}'" in err and str(params) in err
    assert not (tmp_path / "gen").exists()
