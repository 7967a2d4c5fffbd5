"""Build and load the controller's shared library (CasADi external functions).

The library is compiled from ``generated/smcimm_step.c`` and ``generated/smcimm_rollout.c`` (or, for
controller matrices other than the generated ones, from the same files generated in memory) into the
git-ignored ``build/`` directory. Its file name carries the source hash of the generated files and a
digest of their exact content: ``casadi.external`` caches libraries by path, so a path is never
reused for different code.
"""

from __future__ import annotations

import functools
import hashlib
import re
import tempfile
from pathlib import Path

import casadi as ca
import numpy as np

from codegen.ccompile import CompileSettings, compile_c

__all__ = ["BUILD_DIR", "GENERATED_DIR", "LIBRARY_SOURCES", "LibraryError", "library_files",
           "library_path", "build_library", "library_for_model", "load_function"]

_REPOSITORY = Path(__file__).resolve().parents[3]
BUILD_DIR = _REPOSITORY / "build"
GENERATED_DIR = _REPOSITORY / "generated"
#: Files of generated/ compiled into the library (the header is needed to compile them).
LIBRARY_SOURCES = ("smcimm_step.c", "smcimm_step.h", "smcimm_rollout.c")
_HASH = re.compile(rb"Inputs (sha256:[0-9a-f]{64})")


class LibraryError(RuntimeError):
    """The generated sources are missing or inconsistent (run ``python -m codegen``)."""


def library_files(generated_dir: str | Path | None = None) -> dict[str, bytes]:
    """The library's source files read from ``generated_dir`` (default ``generated/``)."""
    generated_dir = Path(generated_dir) if generated_dir is not None else GENERATED_DIR
    files = {}
    for name in LIBRARY_SOURCES:
        path = generated_dir / name
        if not path.is_file():
            raise LibraryError(f"{path}: missing; run `python -m codegen` to generate the controller C code")
        files[name] = path.read_bytes()
    return files


def library_path(files: dict[str, bytes], build_dir: str | Path | None = None) -> Path:
    """Where the library of ``files`` lives: ``build/libsmcimm_<source hash>_<content digest>.so``."""
    match = _HASH.search(files["smcimm_step.c"])
    if match is None:
        raise LibraryError("smcimm_step.c has no source-hash banner; regenerate with `python -m codegen`")
    digest = hashlib.sha256()
    for name in sorted(files):
        digest.update(name.encode() + b"\0" + files[name])
    source = match.group(1).decode()[len("sha256:"):]
    build_dir = Path(build_dir) if build_dir is not None else BUILD_DIR
    return build_dir / f"libsmcimm_{source[:16]}_{digest.hexdigest()[:16]}.so"


def build_library(generated_dir: str | Path | None = None, build_dir: str | Path | None = None, *,
                  files: dict[str, bytes] | None = None,
                  settings: CompileSettings = CompileSettings()) -> Path:
    """Compile the shared library (once: an existing library of the same content is reused).

    Parameters
    ----------
    generated_dir : str or Path, optional
        Directory of the generated sources (default ``generated/``); ignored if ``files`` is given.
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
    files = files if files is not None else library_files(generated_dir)
    path = library_path(files, build_dir)
    if path.is_file():
        return path
    path.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(prefix=".sources-", dir=path.parent) as tmp:
        for name in LIBRARY_SOURCES:
            (Path(tmp) / name).write_bytes(files[name])
        # smcimm_rollout.c includes smcimm_step.c: one translation unit. -fno-semantic-interposition
        # lets gcc inline CasADi's exported helpers (fmin, fmax, ...) despite -fPIC.
        compile_c([Path(tmp) / "smcimm_rollout.c"], path, shared=True,
                  flags=["-std=c99", "-fno-semantic-interposition"], include_dirs=[Path(tmp)],
                  settings=settings)
    return path


def _generated_hash_if_same(model) -> str | None:
    """Source hash of ``generated/eha_matrices.json`` if ``model`` has exactly its matrices."""
    from smcimm.matrices import MatricesError, load_matrices

    try:
        m = load_matrices()
    except MatricesError:
        return None
    pairs = ((model.F, m.F), (model.G, m.G), (model.C, m.sliding_surface),
             (model.F_tilde_max, m.F_tilde_max), (model.G_tilde_max, m.G_tilde_max))
    same = all(np.array_equal(np.asarray(a), np.asarray(b)) for a, b in pairs)
    return m.source_hash if same else None


def library_for_model(model, build_dir: str | Path | None = None, *, sample_time: float = 1e-4,
                      settings: CompileSettings = CompileSettings()) -> Path:
    """The library whose baked constants are ``model`` (a ``codegen.controller.ControllerModel``).

    The checked-in ``generated/`` sources when ``model`` equals the generated matrices (and they are
    present and current); otherwise the sources are generated in memory (a modelling-error variant
    with re-linearised controller matrices, say) and compiled under their own content digest.
    """
    generated_hash = _generated_hash_if_same(model)
    if generated_hash is not None:
        try:
            files = library_files()
            match = _HASH.search(files["smcimm_step.c"])
            if match is not None and match.group(1).decode() == generated_hash:
                return build_library(files=files, build_dir=build_dir, settings=settings)
        except LibraryError:
            pass
    from codegen.embedded import generated_files

    generated = generated_files(model, model.source_hash, sample_time)
    return build_library(files={n: generated[n] for n in LIBRARY_SOURCES}, build_dir=build_dir,
                         settings=settings)


@functools.lru_cache(maxsize=None)
def load_function(library: str, name: str) -> ca.Function:
    """``casadi.external(name, library)``, cached per (path, name) for this process."""
    return ca.external(name, str(library))
