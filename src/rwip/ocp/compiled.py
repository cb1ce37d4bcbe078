"""The compiled-library cache of the OCP solvers: generate C once, load it everywhere.

:func:`nlpsol` builds an NLP solver (IPOPT, CasADi's SQP) on a shared library holding
the NLP's functions and their structured derivatives (:mod:`rwip.ocp.transcription`),
compiled once by :func:`rwip.casadi_build.compile_library` into the cache folder
(``RWIP_CACHE``, default ``~/.cache/rwip/casadi``) under the hash of its C code.

Generating that C takes seconds, so each library is also indexed by a *recipe*: a hash
of the problem's numbers, the solver tag, the compiler flags, the CasADi version and the
source of every module the generated code depends on (:data:`RECIPE_MODULES`). A
process (or Dask worker) with a known recipe loads the library without building the
symbolic NLP; an edit to any of those modules gives a new recipe, hence fresh C (and a
new library only if the C changed).
"""

from __future__ import annotations

import hashlib
import importlib
import inspect
import os
from pathlib import Path
from typing import Any, Callable

import casadi as ca

from rwip.casadi_build import cache_dir, compile_library
from rwip.ocp.problem import OcpProblem
from rwip.ocp.transcription import Nlp, build_nlp

#: Modules whose source is part of every recipe: the plant model the RK4 is written from,
#: the transcription and its derivatives, this module (which functions are compiled) and
#: the solver classes (the derivative functions and solver options each one compiles).
RECIPE_MODULES: tuple[str, ...] = (
    "rwip.plant.model", "rwip.plant.params", "rwip.ocp.transcription", "rwip.ocp.compiled", "rwip.ocp.solver",
)


def _compiled_oracle(name: str, template: ca.Function, nlp: Nlp, extra: list[ca.Function],
                     flags: tuple[str, ...]) -> Path | None:
    """Generate C for the NLP and the derivative functions ``template`` uses; compile (cached).

    The library is keyed by the hash of its C code (:func:`rwip.casadi_build.compile_library`),
    so every process and Dask worker loads the same ``.so`` and only the first one compiles.
    """
    oracle = ca.Function("nlp", [nlp.w, nlp.p], [nlp.f, nlp.g], ["x", "p"], ["f", "g"])
    funcs = [oracle]
    have = {f.name() for f in extra}
    for fname in ("nlp_f", "nlp_g", "nlp_grad_f", "nlp_jac_g", "nlp_hess_l", "nlp_grad"):
        if fname in have:
            continue
        try:
            funcs.append(template.get_function(fname))
        except RuntimeError:
            continue
    funcs.extend(extra)

    def generate(path: str) -> None:
        p = Path(path)
        cg = ca.CodeGenerator(p.name, {"with_header": False})
        for fn in funcs:
            cg.add(fn)
        cg.generate(str(p.parent) + "/")

    return compile_library(generate, name, flags)


def _recipe_key(problem: OcpProblem, tag: str, flags: tuple[str, ...]) -> str | None:
    """Hash of everything the generated C depends on: the problem's numbers, the
    Hessian kind, compiler flags, the CasADi version and the source of the modules that
    write the model and the NLP (:data:`RECIPE_MODULES`; an edit to any of them gives a
    new key)."""
    parts = [repr(problem.key()), tag, " ".join(flags), ca.__version__]
    try:
        for name in RECIPE_MODULES:
            parts.append(inspect.getsource(importlib.import_module(name)))
    except (OSError, TypeError):  # no source (frozen install): always regenerate
        return None
    return hashlib.sha256("\n".join(parts).encode()).hexdigest()[:16]


def _index_path(name: str, recipe: str) -> Path:
    """The index file naming the library compiled from ``recipe``."""
    return cache_dir() / f"{name}_{recipe}.recipe"


def _known_library(name: str, recipe: str | None) -> Path | None:
    """The cached library compiled from ``recipe``, if it is still there."""
    if recipe is None:
        return None
    path = _index_path(name, recipe)
    if not path.exists():
        return None
    lib = Path(path.read_text().strip())
    return lib if lib.exists() else None


def _remember_library(name: str, recipe: str | None, lib: Path) -> None:
    """Point ``recipe``'s index file at ``lib`` (written atomically)."""
    if recipe is None:
        return
    path = _index_path(name, recipe)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    tmp.write_text(str(lib) + "\n")
    os.replace(tmp, path)


def nlpsol(problem: OcpProblem, plugin: str, name: str, tag: str, opts: dict[str, Any],
           derivatives: Callable[[Nlp], tuple[list[ca.Function], dict[str, Any]]],
           compile: bool) -> tuple[ca.Function, Path | None]:
    """The NLP solver ``plugin`` on the compiled library of ``problem``'s functions.

    A known recipe loads the cached library without rebuilding the symbolic NLP or
    generating its C (seconds per process, per Dask worker). Otherwise the NLP is built,
    ``derivatives(nlp)`` gives the structured derivative functions to compile with it
    and the solver options that use them uncompiled; without a compiler (or with
    ``RWIP_COMPILE=0``) the CasADi VM runs the same numbers, slower.

    Parameters
    ----------
    problem : OcpProblem
    plugin : str
        CasADi's NLP solver plugin (``ipopt``, ``sqpmethod``).
    name : str
        Readable prefix of the library and recipe files.
    tag : str
        The derivative kind, part of the recipe (``gn``, ``exact``, ``sqp_hpipm``).
    opts : dict
        Solver options.
    derivatives : callable
        ``derivatives(nlp) -> (functions to compile, options that use them uncompiled)``.
    compile : bool
        Load (or compile) the library; False: the CasADi VM.

    Returns
    -------
    solver : casadi.Function
    library : Path or None
        The loaded library (None: the VM).
    """
    flags = ("-O3",)
    recipe = _recipe_key(problem, tag, flags)
    lib = _known_library(name, recipe) if compile else None
    if lib is not None:
        return ca.nlpsol("rwip_ocp", plugin, str(lib), opts), lib
    nlp = build_nlp(problem)
    extra, vm_opts = derivatives(nlp)
    template = ca.nlpsol("rwip_ocp", plugin, {"x": nlp.w, "p": nlp.p, "f": nlp.f, "g": nlp.g}, {**opts, **vm_opts})
    if compile:
        lib = _compiled_oracle(name, template, nlp, extra, flags)
    if lib is None:
        return template, None
    _remember_library(name, recipe, lib)
    return ca.nlpsol("rwip_ocp", plugin, str(lib), opts), lib

