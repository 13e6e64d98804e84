"""The severity integrand of eq. (12) at one sample, with its derivatives, as compiled C code.

Most of a solve's time goes into evaluating the severity of every obstacle slot at every
quadrature sample, with gradient and Hessian.  CasADi's SX virtual machine does that at about
3 ns per instruction; the same expressions as C code compiled with ``-O2`` run about 3.5 times
faster.  Compiling the whole NLP would give tens of megabytes of C (minutes of gcc), but the
integrand is the same function at every sample, so we compile *one sample's* kernel (a few
hundred kilobytes, a few seconds) and map it over the samples.

The kernel depends only on the slot layout (ellipse and rectangle slot counts, footprint points),
not on the horizon, so a handful of kernels serve every scenario.  Compiled libraries are cached
on disk under ``$CSPLAN_CACHE_DIR`` (default ``~/.cache/csplan``), named by the SHA-256 of their
source, written atomically; a second process loads them in milliseconds.  Without a C compiler
(``$CC``, ``cc`` or ``gcc``) or when compiling fails, :func:`compiled_kernels` returns ``None``
and the planner uses the SX functions, which compute the same numbers.
"""

from __future__ import annotations

import hashlib
import logging
import os
import shutil
import subprocess
import tempfile
import threading
from dataclasses import dataclass
from pathlib import Path

import casadi as ca

from planner.vehicle import NX

log = logging.getLogger(__name__)

N_POSE = 4  # the integrand depends on x, y, heading and speed, not on the steering angle
_lock = threading.Lock()
_loaded: dict[tuple[int, int, int], Kernels | None] = {}


@dataclass(frozen=True)
class Kernels:
    """``value``: (x[5], offs, static, dyn) -> c;  ``gradient``: -> (c, dc/dpose[4]);
    ``hessian``: -> (c, dc/dpose[4], d2c/dpose2[4x4]), pose = (x, y, heading, speed)."""

    value: ca.Function
    gradient: ca.Function
    hessian: ca.Function
    compiled: bool


def symbolic_kernels(sample_cost: ca.Function) -> Kernels:
    """The three kernels as SX functions of the one-sample cost ``sample_cost``."""
    x = ca.SX.sym("x", NX)
    args = [x] + [ca.SX.sym(sample_cost.name_in(i), sample_cost.sparsity_in(i)) for i in range(1, 4)]
    c = sample_cost(*args)
    hess, grad = ca.hessian(c, x[:N_POSE])
    return Kernels(
        ca.Function("csplan_k0", args, [c]),
        ca.Function("csplan_k1", args, [c, grad]),
        ca.Function("csplan_k2", args, [c, grad, hess]),
        compiled=False,
    )


def cache_dir() -> Path:
    return Path(os.environ.get("CSPLAN_CACHE_DIR") or Path.home() / ".cache" / "csplan") / "kernels"


def _compiler() -> str | None:
    for candidate in (os.environ.get("CC"), "cc", "gcc"):
        if candidate and shutil.which(candidate):
            return candidate
    return None


def _build(kernels: Kernels, directory: Path) -> Path | None:
    """C source of the three kernels, compiled to a shared library in ``directory`` (cached)."""
    cc = _compiler()
    if cc is None:
        log.warning("no C compiler found: the planner evaluates the severity with CasADi's SX machine")
        return None
    with tempfile.TemporaryDirectory() as tmp:
        gen = ca.CodeGenerator("kernel.c", {"with_header": False})
        for f in (kernels.value, kernels.gradient, kernels.hessian):
            gen.add(f)
        gen.generate(tmp + os.sep)
        source = Path(tmp, "kernel.c").read_bytes()
        digest = hashlib.sha256(source + cc.encode()).hexdigest()[:24]
        target = directory / f"csplan_kernel_{digest}.so"
        if target.exists():
            return target
        directory.mkdir(parents=True, exist_ok=True)
        partial = Path(tmp, "kernel.so")
        cmd = [cc, "-O2", "-shared", "-fPIC", "-o", str(partial), str(Path(tmp, "kernel.c"))]
        try:
            subprocess.run(cmd, check=True, capture_output=True, timeout=600)
        except (OSError, subprocess.SubprocessError) as err:
            detail = getattr(err, "stderr", b"") or b""
            log.warning("compiling the severity kernel failed (%s): using CasADi's SX machine. %s",
                        err, detail.decode(errors="replace")[:500])
            return None
        # atomic publish: another process may be compiling the same kernel at the same time
        fd, staging = tempfile.mkstemp(dir=directory, suffix=".so.part")
        os.close(fd)
        shutil.copyfile(partial, staging)
        os.replace(staging, target)
        return target


def compiled_kernels(layout: tuple[int, int, int], sample_cost: ca.Function) -> Kernels | None:
    """The compiled kernels of a slot layout (n_ellipse, n_rect, n_points), or ``None``.

    Set ``CSPLAN_KERNEL=sx`` to skip compiling (the SX functions are then used).
    """
    if os.environ.get("CSPLAN_KERNEL", "").lower() == "sx":
        return None
    with _lock:
        if layout in _loaded:
            return _loaded[layout]
        sym = symbolic_kernels(sample_cost)
        path = _build(sym, cache_dir())
        result = None
        if path is not None:
            result = Kernels(
                ca.external("csplan_k0", str(path)),
                ca.external("csplan_k1", str(path)),
                ca.external("csplan_k2", str(path)),
                compiled=True,
            )
        _loaded[layout] = result
        return result
