"""Compile CasADi functions to shared libraries once, cache them, and batch-evaluate them.

Generated C is compiled with the system C compiler into a cache folder keyed by the
hash of the code, so every process (Dask workers included) loads the same library
instead of recompiling (CasADi's ``jit`` recompiles per process and per instance).
Without a compiler, or with ``RWIP_COMPILE=0``, the CasADi virtual machine is used:
slower, same numbers.
"""

from __future__ import annotations

import hashlib
import logging
import os
import shutil
import subprocess
import tempfile
from pathlib import Path
from typing import Callable, Sequence

import casadi as ca
import numpy as np

log = logging.getLogger(__name__)


def cache_dir() -> Path:
    """Folder holding compiled CasADi libraries (``RWIP_CACHE`` or ``~/.cache/rwip``)."""
    root = Path(os.environ.get("RWIP_CACHE", Path.home() / ".cache" / "rwip"))
    path = root / "casadi"
    path.mkdir(parents=True, exist_ok=True)
    return path


def compiler() -> str | None:
    """The C compiler to use, or ``None`` when compilation is off or impossible."""
    if os.environ.get("RWIP_COMPILE", "1") in ("0", "false", "no"):
        return None
    return shutil.which(os.environ.get("CC", "gcc")) or shutil.which("cc")


def compile_library(generate: Callable[[str], None], name: str, flags: Sequence[str] = ("-O2",)) -> Path | None:
    """Generate C with ``generate(c_path)`` and compile it into a cached ``.so``.

    Parameters
    ----------
    generate : callable
        Writes the C source for the library to the path it is given.
    name : str
        Readable prefix of the cached file name.
    flags : sequence of str
        Extra compiler flags.

    Returns
    -------
    pathlib.Path or None
        The shared library, or ``None`` when no compiler is available.
    """
    cc = compiler()
    if cc is None:
        return None
    with tempfile.TemporaryDirectory() as tmp:
        c_file = Path(tmp) / f"{name}.c"
        generate(str(c_file))
        code = c_file.read_bytes()
        key = hashlib.sha256(code + " ".join(flags).encode() + ca.__version__.encode()).hexdigest()[:16]
        target = cache_dir() / f"{name}_{key}.so"
        if target.exists():
            return target
        tmp_so = Path(tmp) / f"{name}.so"
        cmd = [cc, *flags, "-fPIC", "-shared", str(c_file), "-o", str(tmp_so), "-lm"]
        log.info("compiling %s (%d kB of C)", name, len(code) // 1024)
        res = subprocess.run(cmd, capture_output=True, text=True)
        if res.returncode != 0:
            log.warning("compiling %s failed, using the CasADi VM: %s", name, res.stderr[-500:])
            return None
        # Atomic publish: another process may be compiling the same library.
        staged = target.with_suffix(f".{os.getpid()}.tmp")
        shutil.copyfile(tmp_so, staged)
        os.replace(staged, target)
        return target


def generate_c(functions: Sequence[ca.Function], c_path: str) -> None:
    """Write C code for ``functions`` (with their derivatives as needed) to ``c_path``."""
    path = Path(c_path)
    cg = ca.CodeGenerator(path.name, {"with_header": False})
    for f in functions:
        cg.add(f)
    cg.generate(str(path.parent) + os.sep)


def compiled(f: ca.Function, flags: Sequence[str] = ("-O2",)) -> ca.Function:
    """Return ``f`` compiled to native code (cached), or ``f`` itself as a fallback."""
    lib = compile_library(lambda path: generate_c([f], path), f.name(), flags)
    if lib is None:
        return f
    return ca.external(f.name(), str(lib))


class BatchFunction:
    """Evaluate a CasADi function of column-vector inputs on numpy batches.

    ``BatchFunction(f)(a, b, ...)`` takes arrays of shape ``(B, n_i)`` (or ``(n_i,)``,
    broadcast over the batch) and returns arrays of shape ``(B, m_j)``, one per output,
    with matrix outputs flattened column-major. Each row is one independent call; a
    ``map`` per batch size is built once and kept.
    """

    def __init__(self, f: ca.Function, compile: bool = True) -> None:
        for j in range(f.n_out()):
            if not f.sparsity_out(j).is_dense():
                raise ValueError(f"{f.name()}: output {j} must be dense (wrap it in casadi.densify)")
        self.f = compiled(f) if compile else f
        self.n_in = [f.size1_in(i) * f.size2_in(i) for i in range(f.n_in())]
        self.shape_out = [(f.size1_out(j), f.size2_out(j)) for j in range(f.n_out())]
        self._maps: dict[int, ca.Function] = {}

    def _buffer(self, batch: int):
        entry = self._maps.get(batch)
        if entry is None:
            fm = self.f if batch == 1 else self.f.map(batch, "serial")
            entry = fm.buffer()
            self._maps[batch] = entry
        return entry

    def __call__(self, *args: np.ndarray) -> list[np.ndarray]:
        arrays = [np.asarray(a, dtype=float) for a in args]
        batch = max((a.shape[0] for a in arrays if a.ndim == 2), default=1)
        ins = []
        for a, n in zip(arrays, self.n_in):
            if a.ndim == 0:
                a = a.reshape(1)
            if a.ndim == 1:
                a = np.broadcast_to(a, (batch, a.shape[0]))
            if a.shape != (batch, n):
                raise ValueError(f"{self.f.name()}: expected input of shape ({batch}, {n}), got {a.shape}")
            # A C-ordered (B, n) array is the column-major (n, B) matrix the map takes.
            ins.append(np.ascontiguousarray(a))
        # A mapped (r, c) output is (r, c·B) column-major, i.e. row b of a C-ordered
        # (B, r·c) array holds call b's output flattened column-major.
        outs = [np.empty((batch, r * c)) for r, c in self.shape_out]
        buf, trigger = self._buffer(batch)
        for i, a in enumerate(ins):
            buf.set_arg(i, memoryview(a))
        for j, o in enumerate(outs):
            buf.set_res(j, memoryview(o))
        trigger()
        return outs
