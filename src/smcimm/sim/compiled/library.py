"""Build and load the controller's shared library (CasADi external functions) from a generated tree.

The library is compiled from the files of a generated tree that its manifest names
(``smcimm_step.c``, ``smcimm_step.h``, ``smcimm_rollout.c``) into the build directory
(:func:`smcimm.io.resources.build_dir`: ``$SMCIMM_BUILD_DIR``, ``build/`` of a checkout, else
``~/.cache/smcimm``). Its file name carries the source hash of the tree and a digest of the exact
sources and compiler flags: ``casadi.external`` caches libraries by path, so a path is never reused for
different code.

Policy. A tree that is not current (its manifest records other generator inputs than the files now present,
:func:`smcimm.io.generated_manifest.check_current`) is never compiled:
:class:`smcimm.io.generated_manifest.StaleGeneratedError` tells the user to run ``python -m codegen``. The
library of a current tree is loaded if present, else compiled (``python -m smcimm build`` does it ahead), or,
with ``LibraryPolicy(build=False)`` (``--no-build``), refused naming the hashes found and expected. Nothing is
generated here: a scenario variant's tree is generated explicitly
(:func:`smcimm.sim.variant_trees.generate_variant`).

Builds are atomic (:func:`smcimm.sim.compiled.toolchain.compile_c`: a temporary file unique to the process
in the same directory, then ``os.replace``): concurrent builders never expose a half-written library,
and a failed or killed compile leaves nothing at the final path (at most a hidden ``.libsmcimm_*.tmp``
file or ``.sources-*`` directory, never loaded).
"""

from __future__ import annotations

import functools
import hashlib
import re
import sys
import tempfile
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path

import casadi as ca

from smcimm.io import resources
from smcimm.io.generated_manifest import Manifest, check_current, load_manifest
from smcimm.sim.compiled import build_cache
from smcimm.sim.compiled.toolchain import (
    CompileError,
    CompilerNotFoundError,
    CompileSettings,
    compile_c,
    find_compiler,
)

__all__ = [
    "LibraryError",
    "LibraryRefusedError",
    "LibraryPolicy",
    "library_hashes",
    "library_files",
    "library_path",
    "build_library",
    "library_for",
    "load_function",
]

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
        Compile the library when the one of the tree is missing (default). ``False`` (``--no-build``):
        never invoke the compiler; raise :class:`LibraryRefusedError` instead.
    settings : CompileSettings
        Compiler settings of a build (default: -O2 with ``smcimm.sim.compiled.toolchain.HOST_FLAGS``, i.e.
        for this machine's CPU; bit-identical results to a portable build).
    build_dir : Path or None
        Library directory (default :func:`smcimm.io.resources.build_dir`, read at call time).
    """

    build: bool = True
    settings: CompileSettings = field(default_factory=CompileSettings.host)
    build_dir: Path | None = None

    @property
    def library_dir(self) -> Path:
        """``build_dir`` or :func:`smcimm.io.resources.build_dir`."""
        return Path(self.build_dir) if self.build_dir is not None else resources.build_dir()


def _short(source_hash: str) -> str:
    """``sha256:<first 16 hex digits>``, the part a library's file name carries."""
    return source_hash[: len("sha256:") + 16]


def library_hashes(build_dir: str | Path | None = None) -> list[str]:
    """Distinct source hashes (``sha256:`` + 16 hex digits) of the libraries in ``build_dir``, sorted."""
    build_dir = Path(build_dir) if build_dir is not None else resources.build_dir()
    if not build_dir.is_dir():
        return []
    matches = (_LIBRARY_NAME.match(p.name) for p in build_dir.iterdir())
    return sorted({f"sha256:{m.group(1)}" for m in matches if m})


def library_files(manifest: Manifest) -> dict[str, bytes]:
    """The library's source files of ``manifest``'s tree, as they are."""
    files = {}
    for name in manifest.library_sources:
        path = manifest.directory / name
        if not path.is_file():
            raise LibraryError(f"{path}: missing; run `python -m codegen` to generate the controller C code")
        files[name] = path.read_bytes()
    return files


def library_path(
    files: Mapping[str, bytes],
    build_dir: str | Path | None = None,
    flags: tuple[str, ...] | None = None,
) -> Path:
    """Where the library of ``files`` lives: ``libsmcimm_<source hash>_<digest>.so`` in ``build_dir``, the
    digest being of the sources and the compiler ``flags`` (default those of :class:`LibraryPolicy`, read
    at the call: they include the sanitizers of ``$SMCIMM_SANITIZE``)."""
    flags = CompileSettings.host().flags if flags is None else flags
    banner = next((content for name, content in sorted(files.items()) if name.endswith(".c")), b"")
    match = _HASH.search(banner)
    if match is None:
        raise LibraryError(
            "the library sources have no source-hash banner; regenerate with `python -m codegen`"
        )
    digest = hashlib.sha256()
    for name in sorted(files):
        digest.update(name.encode() + b"\0" + files[name])
    digest.update(b"\0".join(flag.encode() for flag in flags))
    source = match.group(1).decode()[len("sha256:") :]
    build_dir = Path(build_dir) if build_dir is not None else resources.build_dir()
    return build_dir / f"libsmcimm_{source[:16]}_{digest.hexdigest()[:16]}.so"


def _compile(manifest: Manifest, files: Mapping[str, bytes], path: Path, settings: CompileSettings) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    find_compiler(settings)  # none: its error alone, no announcement of a compile that cannot run
    print(
        f"smcimm: compiling the controller library (first use of these sources) into {path.parent} ...",
        file=sys.stderr,
        flush=True,
    )
    with tempfile.TemporaryDirectory(prefix=".sources-", dir=path.parent) as tmp:
        for name, content in files.items():
            (Path(tmp) / name).write_bytes(content)
        # Two translation units: smcimm_step.c exports CasADi's entry points; smcimm_rollout.c has
        # the loops over its own private (static) copy of them, inlined. -fno-semantic-interposition
        # lets gcc inline CasADi's exported helpers (fmin, fmax, ...) in smcimm_step.c despite -fPIC.
        sources = [Path(tmp) / name for name in manifest.library_units]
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
            compile_c(
                sources,
                path,
                shared=True,
                flags=flags,
                include_dirs=[Path(tmp)],
                settings=settings.portable(),
            )
    build_cache.prune(path)  # build/ bounded: this hash's libraries and a few recent others


def library_for(generated_dir: str | Path | None = None, policy: LibraryPolicy = LibraryPolicy()) -> Path:
    """The library of a generated tree under ``policy`` (module docstring): loaded if built, else built.

    Parameters
    ----------
    generated_dir : str or Path, optional
        The tree (default :func:`smcimm.io.resources.generated_dir`; a variant's from
        :func:`smcimm.sim.variant_trees.generate_variant`).
    policy : LibraryPolicy

    Returns
    -------
    Path

    Raises
    ------
    smcimm.io.generated_manifest.StaleGeneratedError
        The tree is not generated from the current sources.
    smcimm.io.generated_manifest.ManifestError
        No (valid) manifest.
    LibraryRefusedError
        ``policy.build`` is False and the library is not built.
    LibraryError, smcimm.sim.compiled.toolchain.CompileError
    """
    manifest = load_manifest(generated_dir)
    check_current(manifest)
    files = library_files(manifest)
    path = library_path(files, policy.library_dir, policy.settings.flags)
    if path.is_file():
        return path
    if not policy.build:
        found = ", ".join(library_hashes(policy.library_dir)) or "none"
        # `python -m smcimm build` builds with the default (host) flags only.
        default_flags = policy.settings.flags == CompileSettings.host().flags
        hint = "run `python -m smcimm build`, or " if default_flags else ""
        raise LibraryRefusedError(
            f"--no-build: no controller library of the current sources in {policy.library_dir}: expected "
            f"{path.name} (source hash {_short(manifest.source_hash)}, flags "
            f"{' '.join(policy.settings.flags)}), found libraries of source hash: {found}; "
            f"{hint}drop --no-build"
        )
    _compile(manifest, files, path, policy.settings)
    return path


def build_library(
    generated_dir: str | Path | None = None,
    build_dir: str | Path | None = None,
    *,
    settings: CompileSettings = CompileSettings.host(),
) -> Path:
    """Compile the library of a (current) generated tree, once: a library of the same content is reused.

    Parameters
    ----------
    generated_dir : str or Path, optional
        Default :func:`smcimm.io.resources.generated_dir`.
    build_dir : str or Path, optional
        Default :func:`smcimm.io.resources.build_dir`.
    settings : CompileSettings

    Returns
    -------
    Path

    Raises
    ------
    smcimm.io.generated_manifest.StaleGeneratedError, LibraryError, smcimm.sim.compiled.toolchain.CompileError
    """
    policy = LibraryPolicy(settings=settings, build_dir=Path(build_dir) if build_dir is not None else None)
    return library_for(generated_dir, policy)


@functools.cache
def load_function(library: str, name: str) -> ca.Function:
    """``casadi.external(name, library)``, cached per (path, name) for this process."""
    build_cache.hold(library)  # in use: never pruned while this process runs
    return ca.external(name, str(library))
