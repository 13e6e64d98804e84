"""The condensing of one stage-SQP iteration: the stage derivatives carried along the chain onto the
2N controls, as compiled C or in numpy.

With ``z_k = (x_k, u_k)`` and the stage Jacobians ``A_k = [A^x_k A^u_k]`` (5 x 7), the states'
sensitivities to the controls follow the forward recursion ``G_{k+1} = A^x_k G_k + A^u_k E_k``
(``G_0 = 0``, ``E_k`` picks ``u_k``); causality keeps ``G_k``'s columns of ``u_k`` and later zero.
Onto the controls, the model's gradient is ``sum_k Gz_k^T g1_k + G_N^T gN`` and its Hessian
``sum_k Gz_k^T H1_k Gz_k + G_N^T HN G_N`` (``Gz_k = [G_k; E_k]``, ``G_N`` the pose rows of the
last state), and the lateral rows are ``JL_k Gz_k``.

:class:`Condenser` computes all of it in one call.  The C loop (:data:`_SOURCE`, built by
:func:`planner.native.c_function`) takes the Hessian and the gradient by the backward recursion of
the cost-to-go curvature ``P_k`` and gradient ``lam_k``: O(N^2) work against the direct products'
O(N^3), since the blocks above the diagonal are ``G_k^T S_k`` with a 5 x 2 ``S_k``.  It reads the
upper triangle of each stage's Hessian block (the blocks are symmetric, as every Hessian model of
the stage SQP is).  Without a compiler, or with ``kernel="sx"``, numpy forms the direct products
above (:meth:`Condenser._numpy`, the reference the tests hold the C to, 1e-12 relative).  Both
write the same arrays in place.
"""

from __future__ import annotations

import ctypes
from typing import Any

import numpy as np

from planner import native as _kernel
from planner.model.vehicle import NU, NX
from planner.solvers.stage_kernel import NPOSE, NZ

_SOURCE = r"""
#include <stdint.h>
#include <string.h>
#define NX 5
#define NZ 7
#define NU 2
#define NP 4

/* G_{k+1} = A^x_k G_k + A^u_k E_k on the causal columns; Gz's state rows; the lateral rows
   JL_k Gz_k; then backwards the cost-to-go curvature P_k = Qxx_k + A^x_k' P_{k+1} A^x_k and
   gradient lam_k = qx_k + A^x_k' lam_{k+1} (P_N, lam_N the terminal pose's), from which the
   gradient g_k = qu_k + A^u_k' lam_{k+1}, the diagonal blocks H_kk = Quu_k + A^u_k' P_{k+1} A^u_k
   and the blocks above them H_{<k,k} = G_k' (Qxu_k + A^x_k' P_{k+1} A^u_k). */
void sq_condense(int64_t n, int64_t m, const double *A, const double *H1, const double *g1,
                 const double *gN, const double *HN, const double *JL, double *Gx, double *Gz,
                 double *g, double *H, double *C)
{
  const int64_t nu = NU * n;
  for (int64_t k = 0; k < n; ++k) {
    const double *a = A + k * NX * NZ;
    const double *src = Gx + k * NX * nu;
    double *dst = Gx + (k + 1) * NX * nu;
    const int64_t w = NU * k;
    for (int i = 0; i < NX; ++i) {
      double *row = dst + i * nu;
      for (int64_t c = 0; c < w; ++c) row[c] = 0.0;
      for (int l = 0; l < NX; ++l) {
        const double s = a[i * NZ + l];
        const double *from = src + l * nu;
        for (int64_t c = 0; c < w; ++c) row[c] += s * from[c];
      }
      row[w] = a[i * NZ + NX];
      row[w + 1] = a[i * NZ + NX + 1];
    }
  }
  for (int64_t k = 0; k < n; ++k) {
    const double *gx = Gx + k * NX * nu;
    memcpy(Gz + k * NZ * nu, gx, (size_t)(NX * nu) * sizeof(double));
    const int64_t w = NU * k;                    /* Gz_k = [G_k; E_k]: G_k's columns, then u_k's */
    for (int64_t j = 0; j < m; ++j) {
      const double *jl = JL + (k * m + j) * NZ;
      double *out = C + (k * m + j) * nu;
      for (int64_t c = 0; c < w; ++c) out[c] = 0.0;
      for (int i = 0; i < NX; ++i) {
        const double s = jl[i];
        const double *r = gx + i * nu;
        for (int64_t c = 0; c < w; ++c) out[c] += s * r[c];
      }
      out[w] = jl[NX];
      out[w + 1] = jl[NX + 1];
    }
  }
  double P[NX][NX] = {{0.0}}, lam[NX] = {0.0};
  for (int i = 0; i < NP; ++i) {
    lam[i] = gN[i];
    for (int j = 0; j < NP; ++j) P[i][j] = HN[i * NP + j];
  }
  memset(H, 0, (size_t)(nu * nu) * sizeof(double));
  for (int64_t k = n - 1; k >= 0; --k) {
    const double *a = A + k * NX * NZ;
    const double *q = H1 + k * NZ * NZ;
    const double *gq = g1 + k * NZ;
    double PA[NX][NZ];                           /* P_{k+1} A_k */
    for (int i = 0; i < NX; ++i)
      for (int j = 0; j < NZ; ++j) {
        double s = 0.0;
        for (int l = 0; l < NX; ++l) s += P[i][l] * a[l * NZ + j];
        PA[i][j] = s;
      }
    double APA[NZ][NZ];                          /* A_k' P_{k+1} A_k */
    for (int i = 0; i < NZ; ++i)
      for (int j = 0; j < NZ; ++j) {
        double s = 0.0;
        for (int l = 0; l < NX; ++l) s += a[l * NZ + i] * PA[l][j];
        APA[i][j] = s;
      }
    double S[NX][NU];
    for (int i = 0; i < NX; ++i)
      for (int j = 0; j < NU; ++j) S[i][j] = q[i * NZ + NX + j] + APA[i][NX + j];
    const int64_t col = NU * k;
    for (int i = 0; i < NU; ++i) {
      double s = gq[NX + i];
      for (int l = 0; l < NX; ++l) s += a[l * NZ + NX + i] * lam[l];
      g[col + i] = s;
      for (int j = i; j < NU; ++j)
        H[(col + i) * nu + col + j] = H[(col + j) * nu + col + i] = q[(NX + i) * NZ + NX + j] + APA[NX + i][NX + j];
    }
    const double *gx = Gx + k * NX * nu;         /* G_k: its columns of u_0..u_{k-1} */
    for (int64_t p = 0; p < col; ++p) {
      double h0 = 0.0, h1 = 0.0;
      for (int l = 0; l < NX; ++l) {
        const double v = gx[l * nu + p];
        h0 += v * S[l][0];
        h1 += v * S[l][1];
      }
      H[p * nu + col] = h0;
      H[p * nu + col + 1] = h1;
      H[col * nu + p] = h0;
      H[(col + 1) * nu + p] = h1;
    }
    double next[NX];
    for (int i = 0; i < NX; ++i) {
      double s = gq[i];
      for (int l = 0; l < NX; ++l) s += a[l * NZ + i] * lam[l];
      next[i] = s;
    }
    for (int i = 0; i < NX; ++i) {
      lam[i] = next[i];
      for (int j = 0; j < NX; ++j) P[i][j] = q[i * NZ + j] + APA[i][j];
    }
  }
}
"""


def condense_kernel(kernel: str = "auto", root: str | None = None) -> Any:
    """The compiled condensing (a ctypes function), or ``None`` (numpy): ``kernel="sx"`` (the
    planner's setting for no compiled code) or no working C compiler."""
    if not _kernel.wants_compiled(kernel):
        return None
    i64, ptr = ctypes.c_int64, ctypes.c_void_p
    return _kernel.c_function(_SOURCE, "sq_condense", [i64, i64, *([ptr] * 11)], "the stage QP's condensing",
                              root, flags=("-O3", "-ffp-contract=off"))


_INPUTS = ("A", "H1", "g1", "gN", "HN", "JL")
"""The names of :meth:`Condenser.__call__`'s inputs, in order."""


class Condenser:
    """The condensing of an ``n``-stage, ``m``-substep chain into arrays it owns and rewrites per call:
    ``gx`` dx_k/du (n + 1, 5, 2N), ``gz`` dz_k/du (n, 7, 2N), ``g`` (2N,), ``h`` (2N, 2N) and the lateral
    rows ``lateral`` (n m, 2N).  ``fn``: the compiled kernel (:func:`condense_kernel`) or ``None``."""

    def __init__(self, n: int, m: int, fn: Any) -> None:
        self.n, self.m, self.fn = n, m, fn
        nu = NU * n
        self.gx = np.zeros((n + 1, NX, nu))
        self.gz = np.zeros((n, NZ, nu))
        self.gz[np.arange(n), NX, NU * np.arange(n)] = 1.0
        self.gz[np.arange(n), NX + 1, NU * np.arange(n) + 1] = 1.0
        self.g = np.zeros(nu)
        self.h = np.zeros((nu, nu))
        self.lateral = np.zeros((n * m, nu))
        self._shapes = ((n, NX, NZ), (n, NZ, NZ), (n, NZ), (NPOSE,), (NPOSE, NPOSE), (n, m, NZ))  # as _INPUTS
        # numpy's views of the recursion: the columns of u_0..u_{k-1} at k and k + 1, and G_{1..n} by
        # stage and control block (its [k, :, k] are the blocks dx_{k+1}/du_k)
        self._src = [self.gx[k, :, :NU * k] for k in range(n)]
        self._dst = [self.gx[k + 1, :, :NU * k] for k in range(n)]
        self._blocks = self.gx[1:].reshape(n, NX, n, NU)
        self._ar = np.arange(n)

    @property
    def compiled(self) -> bool:
        """Whether the C loop condenses (else numpy)."""
        return self.fn is not None

    def __call__(self, A: np.ndarray, H1: np.ndarray, g1: np.ndarray, gN: np.ndarray, HN: np.ndarray,
                 JL: np.ndarray) -> None:
        """Condense the stage Jacobians ``A`` (n, 5, 7), Hessian blocks ``H1`` (n, 7, 7), gradients ``g1``
        (n, 7), the terminal pose's ``gN`` (4,) and ``HN`` (4, 4), and the lateral rows ``JL`` (n, m, 7)."""
        got = (A.shape, H1.shape, g1.shape, gN.shape, HN.shape, JL.shape)
        if got != self._shapes:
            wrong = [f"{name} {g} (want {w})" for name, g, w in zip(_INPUTS, got, self._shapes, strict=True) if g != w]
            raise ValueError("condensing a chain of other sizes: " + ", ".join(wrong))
        if self.fn is None:
            self._numpy(A, H1, g1, gN, HN, JL)
            return
        arrays = [np.ascontiguousarray(a, dtype=np.float64) for a in (A, H1, g1, gN, HN, JL)]
        outs = (self.gx, self.gz, self.g, self.h, self.lateral)
        self.fn(self.n, self.m, *(a.ctypes.data for a in arrays), *(o.ctypes.data for o in outs))

    def _numpy(self, A: np.ndarray, H1: np.ndarray, g1: np.ndarray, gN: np.ndarray, HN: np.ndarray,
               JL: np.ndarray) -> None:
        n, nu = self.n, NU * self.n
        gx, gz = self.gx, self.gz
        self._blocks[self._ar, :, self._ar, :] = A[:, :, NX:]  # dx_{k+1}/du_k, all k at once
        for a, src, dst in zip(A[:, :, :NX], self._src, self._dst, strict=True):
            np.matmul(a, src, out=dst)  # causal: x_{k+1} depends on u_0..u_k only, the rest stays 0
        gz[:, :NX] = gx[:n]
        pose = gx[n, :NPOSE]
        self.g[:] = np.einsum("kin,ki->n", gz, g1) + pose.T @ gN
        W = np.matmul(H1, gz)
        self.h[:] = gz.reshape(n * NZ, nu).T @ W.reshape(n * NZ, nu) + pose.T @ HN @ pose
        self.lateral[:] = np.matmul(JL, gz).reshape(n * self.m, nu)
