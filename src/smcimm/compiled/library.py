"""Build and load the controller's shared library (CasADi external functions).

The library is compiled from ``generated/smcimm_step.c`` and ``generated/smcimm_rollout.c`` (or, for
controller matrices other than the generated ones, from the same files generated in memory) into the
git-ignored ``build/`` directory. Its file name carries the source hash of the generated files and a
digest of their exact content: ``casadi.external`` caches libraries by path, so a path is never
reused for different code.

Staleness policy (issue 5). The *current* source hash is ``codegen.generate.source_hash`` of the
default parameter file, i.e. the hash ``python -m codegen`` would write into the banners now.

* ``generated/`` current (every banner carries the current hash): its files are compiled (once).
* ``generated/`` stale (sources edited, not regenerated) or incomplete: its C is never compiled. By
  default the library's sources are generated in memory from the current generator code (with the
  same controller constants and the current hash; for unchanged matrices these are exactly the bytes
  ``python -m codegen`` would write) and one warning line goes to stderr (once per process). With
  ``LibraryPolicy(build=False)`` (``--no-build``) a :class:`LibraryRefusedError` names both hashes.
* The library of those sources present in ``build/``: loaded. Absent (e.g. only libraries of older
  hashes are there): compiled, or, with ``build=False``, refused naming the hashes found and expected.
  So a library whose hash is not that of the current sources is never loaded.

Builds are atomic (``codegen.ccompile.compile_c``: a temporary file unique to the process in the same
directory, then ``os.replace``): concurrent builders never expose a half-written library, and a failed
or killed compile leaves nothing at the final path (at most a hidden ``.libsmcimm_*.tmp`` file or
``.sources-*`` directory, never loaded).
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import json
import re
import sys
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Mapping

import casadi as ca
import numpy as np

from codegen.ccompile import CompileError, CompilerNotFoundError, CompileSettings, compile_c, find_compiler
from smcimm.compiled import build_cache

__all__ = ["BUILD_DIR", "GENERATED_DIR", "LIBRARY_SOURCES", "LibraryError", "LibraryRefusedError",
           "LibraryPolicy", "current_source_hash", "generated_hashes", "library_hashes", "library_files",
           "library_path", "library_sources", "build_library", "library_for_model", "load_function"]

_REPOSITORY = Path(__file__).resolve().parents[3]
BUILD_DIR = _REPOSITORY / "build"
GENERATED_DIR = _REPOSITORY / "generated"
#: Files of generated/ compiled into the library (the header is needed to compile them).
LIBRARY_SOURCES = ("smcimm_step.c", "smcimm_step.h", "smcimm_rollout.c")
_MATRICES = "eha_matrices.json"
_HASH = re.compile(rb"Inputs (sha256:[0-9a-f]{64})")
_LIBRARY_NAME = re.compile(r"^libsmcimm_([0-9a-f]{16})_([0-9a-f]{16})\.so$")


class LibraryError(RuntimeError):
    """The generated sources are missing or inconsistent (run ``python -m codegen``)."""


class LibraryRefusedError(LibraryError):
    """``--no-build``: the library would have to be built; the message names the hashes found and expected."""


@dataclass(frozen=True)
class LibraryPolicy:
    """How the compiled backend finds its library (frozen: built once, e.g. from the command line).

    Attributes
    ----------
    build : bool
        Compile the library when the one of the current sources is missing (default). ``False``
        (``--no-build``): never invoke the compiler; raise :class:`LibraryRefusedError` instead.
    settings : CompileSettings
        Compiler settings of a build (default: -O2 with ``codegen.ccompile.HOST_FLAGS``, i.e. for this
        machine's CPU; bit-identical results to a portable build).
    build_dir : Path or None
        Library directory (default :data:`BUILD_DIR`, read at call time).
    generated_dir : Path or None
        The generated tree checked against the current sources (default :data:`GENERATED_DIR`).
    """

    build: bool = True
    settings: CompileSettings = field(default_factory=CompileSettings.host)
    build_dir: Path | None = None
    generated_dir: Path | None = None

    @property
    def library_dir(self) -> Path:
        """``build_dir`` or :data:`BUILD_DIR`."""
        return Path(self.build_dir) if self.build_dir is not None else BUILD_DIR

    @property
    def generated(self) -> Path:
        """``generated_dir`` or :data:`GENERATED_DIR`."""
        return Path(self.generated_dir) if self.generated_dir is not None else GENERATED_DIR


def _short(source_hash: str) -> str:
    """``sha256:<first 16 hex digits>``, the part a library's file name carries."""
    return source_hash[:len("sha256:") + 16]


def current_source_hash() -> str:
    """``codegen.generate.source_hash`` of the default parameter file: what generated/ must carry.

    Raises
    ------
    model.errors.ModelInputError
        The parameter file is invalid.
    """
    from codegen.generate import source_hash
    from model.parameters import load_parameters

    return source_hash(load_parameters())


def generated_hashes(generated_dir: str | Path | None = None) -> dict[str, str | None]:
    """Source hash in each banner of the library sources and ``eha_matrices.json`` (None: missing file
    or no banner)."""
    generated_dir = Path(generated_dir) if generated_dir is not None else GENERATED_DIR
    found: dict[str, str | None] = {}
    for name in LIBRARY_SOURCES:
        try:
            match = _HASH.search((generated_dir / name).read_bytes())
        except OSError:
            match = None
        found[name] = match.group(1).decode() if match else None
    try:
        found[_MATRICES] = str(json.loads((generated_dir / _MATRICES).read_text(encoding="utf-8"))["source_hash"])
    except (OSError, ValueError, KeyError, TypeError):
        found[_MATRICES] = None
    return found


def library_hashes(build_dir: str | Path | None = None) -> list[str]:
    """Distinct source hashes (``sha256:`` + 16 hex digits) of the libraries in ``build_dir``, sorted."""
    build_dir = Path(build_dir) if build_dir is not None else BUILD_DIR
    if not build_dir.is_dir():
        return []
    matches = (_LIBRARY_NAME.match(p.name) for p in build_dir.iterdir())
    return sorted({f"sha256:{m.group(1)}" for m in matches if m})


def library_files(generated_dir: str | Path | None = None) -> dict[str, bytes]:
    """The library's source files read from ``generated_dir`` (default ``generated/``), as they are."""
    generated_dir = Path(generated_dir) if generated_dir is not None else GENERATED_DIR
    files = {}
    for name in LIBRARY_SOURCES:
        path = generated_dir / name
        if not path.is_file():
            raise LibraryError(f"{path}: missing; run `python -m codegen` to generate the controller C code")
        files[name] = path.read_bytes()
    return files


def library_path(files: Mapping[str, bytes], build_dir: str | Path | None = None,
                 flags: tuple[str, ...] = CompileSettings.host().flags) -> Path:
    """Where the library of ``files`` lives: ``build/libsmcimm_<source hash>_<digest>.so``, the digest
    being of the sources and the compiler ``flags`` (default those of :class:`LibraryPolicy`)."""
    match = _HASH.search(files["smcimm_step.c"])
    if match is None:
        raise LibraryError("smcimm_step.c has no source-hash banner; regenerate with `python -m codegen`")
    digest = hashlib.sha256()
    for name in sorted(files):
        digest.update(name.encode() + b"\0" + files[name])
    digest.update(b"\0".join(flag.encode() for flag in flags))
    source = match.group(1).decode()[len("sha256:"):]
    build_dir = Path(build_dir) if build_dir is not None else BUILD_DIR
    return build_dir / f"libsmcimm_{source[:16]}_{digest.hexdigest()[:16]}.so"


def build_library(generated_dir: str | Path | None = None, build_dir: str | Path | None = None, *,
                  files: Mapping[str, bytes] | None = None,
                  settings: CompileSettings = CompileSettings.host()) -> Path:
    """Compile the shared library (once: an existing library of the same content is reused).

    Parameters
    ----------
    generated_dir : str or Path, optional
        Directory of generated sources, compiled as they are (``python -m codegen --build`` passes
        the tree it has just written). Without ``generated_dir`` and ``files``: the library of the
        current sources and the generated matrices, :func:`library_for_model` under the default
        :class:`LibraryPolicy` (a stale ``generated/`` is not compiled).
    build_dir : str or Path, optional
        Output directory (default ``build/`` of the checkout, git-ignored).
    files : dict of str -> bytes, optional
        The sources themselves (:data:`LIBRARY_SOURCES`), e.g. generated in memory.
    settings : CompileSettings

    Returns
    -------
    Path
        The library.

    Raises
    ------
    LibraryError
        Missing sources.
    codegen.ccompile.CompileError
        No compiler, or the compile failed (the message carries the compiler's output).
    """
    if files is None and generated_dir is None:
        from smcimm.compiled.rollout import default_model

        return library_for_model(default_model(), build_dir, settings=settings)
    files = files if files is not None else library_files(generated_dir)
    path = library_path(files, build_dir, settings.flags)
    if path.is_file():
        return path
    path.parent.mkdir(parents=True, exist_ok=True)
    find_compiler(settings)  # none: its error alone, no announcement of a compile that cannot run
    print(f"smcimm: compiling the controller library (first use of these sources) into {path.parent} ...",
          file=sys.stderr, flush=True)
    with tempfile.TemporaryDirectory(prefix=".sources-", dir=path.parent) as tmp:
        for name in LIBRARY_SOURCES:
            (Path(tmp) / name).write_bytes(files[name])
        # Two translation units: smcimm_step.c exports CasADi's entry points; smcimm_rollout.c has
        # the loops over its own private (static) copy of them, inlined. -fno-semantic-interposition
        # lets gcc inline CasADi's exported helpers (fmin, fmax, ...) in smcimm_step.c despite -fPIC.
        sources = [Path(tmp) / "smcimm_step.c", Path(tmp) / "smcimm_rollout.c"]
        flags = ["-std=c99", "-fno-semantic-interposition"]
        try:
            compile_c(sources, path, shared=True, flags=flags, include_dirs=[Path(tmp)], settings=settings)
        except CompilerNotFoundError:
            raise
        except CompileError:
            if settings.portable() == settings:
                raise
            # A compiler that rejects the host flags (HOST_FLAGS): the portable build computes the
            # same numbers. It keeps the file name of the requested settings.
            compile_c(sources, path, shared=True, flags=flags, include_dirs=[Path(tmp)],
                      settings=settings.portable())
    build_cache.prune(path)  # build/ bounded: this hash's libraries and a few recent others
    return path


def _is_generated_model(model, generated_dir: Path) -> bool:
    """``model`` has exactly the matrices of ``generated_dir/eha_matrices.json``."""
    from smcimm.matrices import MatricesError, load_matrices

    try:
        m = load_matrices(generated_dir / _MATRICES)
    except MatricesError:
        return False
    if float(getattr(model, "gain_offset", 0.0)) != 0.0:     # generated/ holds the paper's gain only
        return False
    pairs = ((model.F, m.F), (model.G, m.G), (model.C, m.sliding_surface),
             (model.F_tilde_max, m.F_tilde_max), (model.G_tilde_max, m.G_tilde_max))
    return all(np.shape(a) == np.shape(b) and np.array_equal(np.asarray(a), np.asarray(b)) for a, b in pairs)


@dataclass(frozen=True)
class _Generation:
    """Cache key of an in-memory generation: the model's constants (digest), hash and sample time."""

    digest: str
    source_hash: str
    sample_time: float
    model: object = field(compare=False, hash=False, repr=False)

    @classmethod
    def of(cls, model, source_hash: str, sample_time: float) -> "_Generation":
        digest = hashlib.sha256(repr(tuple(model.mode_names)).encode())
        for array in (model.F, model.G, model.C, model.F_tilde_max, model.G_tilde_max):
            array = np.ascontiguousarray(array, dtype=float)
            digest.update(repr(array.shape).encode() + array.tobytes())
        digest.update(repr(float(getattr(model, "gain_offset", 0.0))).encode())
        return cls(digest.hexdigest(), source_hash, float(sample_time), model)


@functools.lru_cache(maxsize=8)
def _generate_in_memory(key: _Generation) -> tuple[tuple[str, bytes], ...]:
    """The library sources of ``key.model`` from the current generator code (cached: ~0.3 s)."""
    from codegen.embedded import generated_files

    files = generated_files(key.model, key.source_hash, key.sample_time)
    return tuple((name, files[name]) for name in LIBRARY_SOURCES)


@functools.lru_cache(maxsize=None)
def _warn_once(message: str) -> None:
    """Print ``message`` to stderr, once per process (sweep workers resolve the library per seed)."""
    print(message, file=sys.stderr)


def _describe(found: Mapping[str, str | None]) -> str:
    """The hashes found in generated/: one, or per file when they differ or files are missing."""
    values = set(found.values())
    if len(values) == 1 and None not in values:
        return _short(next(iter(values)))
    return ", ".join(f"{name}: {_short(h) if h else 'missing'}" for name, h in found.items())


def library_sources(model, policy: LibraryPolicy = LibraryPolicy(), *,
                    sample_time: float = 1e-4) -> dict[str, bytes]:
    """The sources of ``model``'s library under ``policy`` (module docstring), compiler never invoked.

    Parameters
    ----------
    model : codegen.controller.ControllerModel
    policy : LibraryPolicy
    sample_time : float
        T [s] (only documented in the generated header).

    Returns
    -------
    dict of str -> bytes
        :data:`LIBRARY_SOURCES`, banners carrying :func:`current_source_hash`.

    Raises
    ------
    LibraryRefusedError
        ``policy.build`` is False and generated/ is stale.
    """
    expected = current_source_hash()
    generated = policy.generated
    if _is_generated_model(model, generated):
        found = generated_hashes(generated)
        if set(found.values()) == {expected}:
            return library_files(generated)
        if not policy.build:
            raise LibraryRefusedError(
                f"--no-build: {generated} is stale: it carries source hash {_describe(found)}, the current "
                f"sources' is {_short(expected)}; run `python -m codegen --build`, or drop --no-build to "
                "build from the current sources")
        _warn_once(f"smcimm: warning: {generated} is stale (source hash {_describe(found)}, current sources "
                   f"{_short(expected)}): compiling the controller from the current sources generated in "
                   "memory; run `python -m codegen` to regenerate it")
    return dict(_generate_in_memory(_Generation.of(model, expected, sample_time)))


def library_for_model(model, build_dir: str | Path | None = None, *, sample_time: float = 1e-4,
                      settings: CompileSettings | None = None,
                      policy: LibraryPolicy = LibraryPolicy()) -> Path:
    """The library whose baked constants are ``model`` (a ``codegen.controller.ControllerModel``),
    built from the current sources (module docstring).

    The checked-in ``generated/`` sources when ``model`` equals the generated matrices and generated/
    is current; otherwise the sources are generated in memory (a modelling-error variant with
    re-linearised controller matrices, or a stale generated/) and compiled under their own digest.

    Parameters
    ----------
    model : ControllerModel
    build_dir : str or Path, optional
        Overrides ``policy.build_dir``.
    sample_time : float
    settings : CompileSettings, optional
        Overrides ``policy.settings``.
    policy : LibraryPolicy

    Returns
    -------
    Path

    Raises
    ------
    LibraryRefusedError
        ``policy.build`` is False and the library would have to be built (or generated/ is stale).
    LibraryError, codegen.ccompile.CompileError
    """
    if build_dir is not None:
        policy = dataclasses.replace(policy, build_dir=Path(build_dir))
    if settings is not None:
        policy = dataclasses.replace(policy, settings=settings)
    files = library_sources(model, policy, sample_time=sample_time)
    path = library_path(files, policy.library_dir, policy.settings.flags)
    if path.is_file():
        return path
    if not policy.build:
        found = ", ".join(library_hashes(policy.library_dir)) or "none"
        # `python -m codegen --build` builds with the default (host) flags only.
        default_flags = policy.settings.flags == CompileSettings.host().flags
        hint = "run `python -m codegen --build`, or " if default_flags else ""
        raise LibraryRefusedError(
            f"--no-build: no controller library of the current sources in {policy.library_dir}: expected "
            f"{path.name} (source hash {_short(current_source_hash())}, flags "
            f"{' '.join(policy.settings.flags)}), found libraries of source hash: {found}; "
            f"{hint}drop --no-build")
    return build_library(files=files, build_dir=policy.library_dir, settings=policy.settings)


@functools.lru_cache(maxsize=None)
def load_function(library: str, name: str) -> ca.Function:
    """``casadi.external(name, library)``, cached per (path, name) for this process."""
    build_cache.hold(library)  # in use: never pruned while this process runs
    return ca.external(name, str(library))
