"""The severity integrand of eq. (12) at one sample, with its derivatives, as compiled C code.

Most of a solve's time goes into evaluating the severity of every obstacle slot at every
quadrature sample, with gradient and Hessian.  The same expressions as C code compiled with
``-O2`` run several times faster than in CasADi's SX virtual machine (see docs/performance.md).
Compiling the whole NLP would give tens of megabytes of C (minutes of gcc), but the
integrand is the same function at every sample, so we compile *one sample's* kernel (a few
hundred kilobytes, a few seconds) and map it over the samples.

The kernel depends only on the slot layout (ellipse and rectangle slot counts, footprint points),
not on the horizon, so a handful of kernels serve every scenario.  Compiled libraries are cached
on disk under ``PlannerOptions.kernel_cache`` (default ``~/.cache/csplan``), named by the SHA-256 of their
source, written atomically; a second process loads them in milliseconds.  Without a C compiler
(``$CC``, ``cc`` or ``gcc``) or when compiling fails, :func:`compiled_kernels` returns ``None``
and the planner uses the SX functions, which compute the same numbers.

Faults never stop a plan: a cache folder that cannot be written (read-only, full) makes the kernel
compile into a private temporary folder of this process, with a warning; a cached library that
does not load (truncated, foreign) is rebuilt there; a compiler that fails gives the SX fallback.
:func:`kernel_status` says which of these happened, for the service's health report.
"""

from __future__ import annotations

import ctypes
import hashlib
import logging
import os
import shutil
import subprocess
import tempfile
import threading
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import casadi as ca

from planner.model.vehicle import NX

log = logging.getLogger(__name__)

N_POSE = 4  # the integrand depends on x, y, heading and speed, not on the steering angle
_lock = threading.Lock()
_loaded: dict[tuple[tuple[int, int, int], str], Kernels | None] = {}
_private: Path | None = None  # this process's fallback folder when the cache cannot be written
_events: dict[str, str] = {}  # what went wrong, by kind, for kernel_status()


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


DEFAULT_CACHE_ROOT = Path.home() / ".cache" / "csplan"


def wants_compiled(kernel: str, choices: Sequence[str] = ("auto", "sx")) -> bool:
    """Whether a ``kernel`` option asks for compiled code ("auto": where a C compiler works; the
    others are the planner's uncompiled routes); a value not among ``choices`` is refused."""
    if kernel not in choices:
        names = [repr(c) for c in choices]
        raise ValueError(f"kernel must be {', '.join(names[:-1])} or {names[-1]}, not {kernel!r}")
    return kernel == "auto"


def cache_dir(root: str | Path | None = None) -> Path:
    """Where compiled kernels are kept: ``root/kernels`` (default root ``~/.cache/csplan``).

    The root is :attr:`planner.PlannerOptions.kernel_cache` (the service fills it from
    ``CSPLAN_CACHE_DIR``); the planner itself reads no environment variables.
    """
    return Path(root or DEFAULT_CACHE_ROOT) / "kernels"


def _compiler() -> str | None:
    for candidate in (os.environ.get("CC"), "cc", "gcc"):
        if candidate and shutil.which(candidate):
            return candidate
    return None


def _note(kind: str, message: str) -> None:
    if _events.get(kind) != message:
        log.warning("%s", message)
    _events[kind] = message


def _private_dir() -> Path:
    """A folder of this process for kernels when the cache folder cannot be written."""
    global _private
    if _private is None:
        _private = Path(tempfile.mkdtemp(prefix="csplan-kernels-"))
    return _private


def kernel_status(mode: str = "auto", root: str | Path | None = None) -> str:
    """How severity kernels are evaluated with ``PlannerOptions(kernel=mode, kernel_cache=root)``:
    ``"c (...)"`` compiled, or ``"sx (reason)"``."""
    if mode == "sx":
        return "sx (chosen: kernel = 'sx')"
    cc = _compiler()
    if cc is None:
        return "sx (no C compiler found: install gcc for compiled kernels, about 4x faster)"
    if "compile" in _events:
        return f"sx ({_events['compile']})"
    where = f"{_private} (the cache folder {cache_dir(root)} is not writable)" if _private else str(cache_dir(root))
    notes = "; ".join(v for k, v in _events.items() if k not in ("cache", "compile"))
    return f"c (compiled with {cc}, cache {where}{'; ' + notes if notes else ''})"


def _build(kernels: Kernels | Sequence[ca.Function], directory: Path, *, extra: str = "",
           flags: tuple[str, ...] = ("-O2",), prefix: str = "csplan_kernel", what: str = "the severity kernel",
           fallback: str = "CasADi's SX machine") -> Path | None:
    """C source of the three kernels (or of the given functions, then the C source ``extra``),
    compiled with ``flags`` to a shared library ``prefix_<hash>.so`` in ``directory`` (cached by the
    SHA-256 of the source, the compiler and the flags); ``None`` (and a note naming ``what`` and
    ``fallback``, what the caller uses instead) when there is no compiler or compiling fails.

    A ``directory`` that cannot be written makes it compile into :func:`_private_dir` instead."""
    cc = _compiler()
    if cc is None:
        _note("compiler", "no C compiler found: the planner evaluates the severity with CasADi's SX machine")
        return None
    with tempfile.TemporaryDirectory() as tmp:
        src = Path(tmp, "kernel.c")
        functions = (kernels.value, kernels.gradient, kernels.hessian) if isinstance(kernels, Kernels) else kernels
        if functions:
            gen = ca.CodeGenerator("kernel.c", {"with_header": False})
            for f in functions:
                gen.add(f)
            gen.generate(tmp + os.sep)
        source = (src.read_bytes() if functions else b"") + extra.encode()
        src.write_bytes(source)
        digest = hashlib.sha256(source + " ".join((cc, *flags)).encode()).hexdigest()[:24]
        name = f"{prefix}_{digest}.so"
        for folder in (directory, _private):
            if folder is not None and (folder / name).is_file():
                return folder / name
        partial = Path(tmp, "kernel.so")
        cmd = [cc, *flags, "-shared", "-fPIC", "-o", str(partial), str(src), "-lm"]
        try:
            subprocess.run(cmd, check=True, capture_output=True, timeout=600)
        except (OSError, subprocess.SubprocessError) as err:
            detail = getattr(err, "stderr", b"") or b""
            _note("compile", f"compiling {what} with {cc} failed ({err}): using {fallback}. "
                             + detail.decode(errors="replace")[:300])
            return None
        return _publish(partial, directory, name)


def _publish(built: Path, directory: Path, name: str) -> Path:
    """Copy ``built`` to ``directory / name`` atomically (another process may be compiling the same
    kernel); to :func:`_private_dir` when ``directory`` cannot be written (read-only, full)."""
    try:
        directory.mkdir(parents=True, exist_ok=True)
        return _copy_atomic(built, directory / name)
    except OSError as err:
        private = _private_dir()
        _note("cache", f"the kernel cache {directory} cannot be written ({err}); compiled kernels go to {private}")
        return _copy_atomic(built, private / name)


def _copy_atomic(src: Path, target: Path) -> Path:
    fd, staging = tempfile.mkstemp(dir=target.parent, suffix=".so.part")
    try:
        os.close(fd)
        shutil.copyfile(src, staging)
        os.replace(staging, target)
    except BaseException:
        Path(staging).unlink(missing_ok=True)
        raise
    return target


def _load(path: Path) -> Kernels:
    return Kernels(
        ca.external("csplan_k0", str(path)),
        ca.external("csplan_k1", str(path)),
        ca.external("csplan_k2", str(path)),
        compiled=True,
    )


def compiled_kernels(layout: tuple[int, int, int], sample_cost: ca.Function,
                     root: str | Path | None = None) -> Kernels | None:
    """The compiled kernels of a slot layout (n_ellipse, n_rect, n_points), or ``None`` (use SX).

    ``root``: the cache root (:func:`cache_dir`).
    """
    with _lock:
        if (layout, str(cache_dir(root))) in _loaded:
            return _loaded[(layout, str(cache_dir(root)))]
        sym = symbolic_kernels(sample_cost)
        result = None
        try:
            path = _build(sym, cache_dir(root))
        except OSError as err:  # e.g. no space left even for the private folder
            _note("compile", f"building the severity kernel failed ({err}): using CasADi's SX machine")
            path = None
        if path is not None:
            try:
                result = _load(path)
            except Exception as err:  # noqa: BLE001 - a broken cached library must not stop the plan
                _note("load", f"the cached kernel {path.name} did not load ({str(err)[:200]}); rebuilt")
                result = _rebuild(sym, path)
        _loaded[(layout, str(cache_dir(root)))] = result
        return result


def _rebuild(sym: Kernels, broken: Path) -> Kernels | None:
    """Compile again into the private folder after ``broken`` failed to load; None: use SX."""
    try:
        path = _build(sym, _private_dir() / "rebuilt")
        if path is not None and path != broken:
            return _load(path)
    except Exception as err:  # noqa: BLE001
        _note("compile", f"rebuilding the severity kernel failed ({str(err)[:200]}): using CasADi's SX machine")
    else:
        _note("compile", "the rebuilt severity kernel did not load: using CasADi's SX machine")
    return None


_c_loaded: dict[tuple[str, str, str, tuple[str, ...]], Any] = {}


def c_function(source: str, name: str, argtypes: Sequence[Any], what: str,
               root: str | Path | None = None, flags: tuple[str, ...] = ("-O2", "-ffp-contract=off")) -> Any:
    """The C function ``name`` of ``source`` (plain C, no CasADi) as a ctypes function returning
    nothing, or ``None`` where no C compiler works (the caller uses its numpy code).

    Compiled once per process, source, flags and cache root by :func:`_build` (by default ``-O2``
    and no fused multiply-adds: the operations in the order the source writes them), cached on disk.
    """
    key = (source, name, str(cache_dir(root)), flags)
    with _lock:
        if key not in _c_loaded:
            fn = None
            try:
                path = _build([], cache_dir(root), extra=source, flags=flags,
                              prefix="csplan_ckernel", what=what, fallback="numpy")
                if path is not None:
                    fn = getattr(ctypes.CDLL(str(path)), name)
                    fn.restype = None
                    fn.argtypes = list(argtypes)
            except Exception as err:  # noqa: BLE001 - a broken library or cache must not stop a plan
                log.warning("%s not available (%s): using numpy", what, str(err)[:200])
                fn = None
            _c_loaded[key] = fn
        return _c_loaded[key]
