"""The QP's condensing (:mod:`planner.solvers.condensing`): the compiled backward recursion gives the
numbers of the direct products of the sensitivities, on random chains and on the linearisations a
plan of the paper's scenario builds, and the stage SQP reaches the same minimum with either."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from planner import load_scenario
from planner.formulation.stage_data import StageData
from planner.formulation.transcription import transcribe
from planner.model.vehicle import NU, NX
from planner.options import PlannerOptions
from planner.search.seeds import make_seeds
from planner.solvers import stage_sqp
from planner.solvers.condensing import Condenser, condense_kernel
from planner.solvers.stage_kernel import NPOSE, NZ
from planner.solvers.stage_sqp import StageProblem

SCENARIOS = Path(__file__).resolve().parents[3] / "scenarios"
OUTPUTS = ("gx", "gz", "g", "h", "lateral")

pytestmark = pytest.mark.skipif(condense_kernel() is None, reason="no working C compiler")


def _random_chain(rng: np.random.Generator, n: int, m: int) -> tuple[np.ndarray, ...]:
    """A stable random chain (A^x near the identity, as a short RK4 stage is) with symmetric Hessian blocks."""
    A = rng.normal(scale=0.3, size=(n, NX, NZ))
    A[:, :, :NX] += np.eye(NX)
    H1 = rng.normal(size=(n, NZ, NZ))
    H1 = H1 + H1.transpose(0, 2, 1)
    HN = rng.normal(size=(NPOSE, NPOSE))
    return A, H1, rng.normal(size=(n, NZ)), rng.normal(size=NPOSE), HN + HN.T, rng.normal(size=(n, m, NZ))


def _condensed(fn: object, n: int, m: int, chain: tuple[np.ndarray, ...]) -> Condenser:
    c = Condenser(n, m, fn)
    c(*chain)
    return c


def _assert_same(compiled: Condenser, numpy: Condenser) -> None:
    for name in OUTPUTS:
        a, b = getattr(compiled, name), getattr(numpy, name)
        scale = max(float(np.abs(b).max()), 1e-300)
        assert np.abs(a - b).max() <= 1e-12 * scale, name


@pytest.mark.parametrize(("n", "m", "seed"), [(1, 1, 0), (2, 4, 1), (7, 3, 2), (36, 4, 3), (60, 2, 4)])
def test_the_compiled_condensing_gives_the_direct_products(n: int, m: int, seed: int) -> None:
    chain = _random_chain(np.random.default_rng(seed), n, m)
    compiled = _condensed(condense_kernel(), n, m, chain)
    _assert_same(compiled, _condensed(None, n, m, chain))
    # causality: x_k depends on u_0..u_{k-1} only
    for k in range(n + 1):
        assert not compiled.gx[k, :, NU * k:].any()
    assert np.array_equal(compiled.h, compiled.h.T)


def test_a_second_call_rewrites_every_output() -> None:
    rng = np.random.default_rng(5)
    first, second = _random_chain(rng, 12, 4), _random_chain(rng, 12, 4)
    reused = _condensed(condense_kernel(), 12, 4, first)
    reused(*second)
    _assert_same(reused, _condensed(None, 12, 4, second))


def test_the_plans_qps_condense_alike_and_the_sqp_reaches_the_same_minimum(monkeypatch: pytest.MonkeyPatch) -> None:
    sc = load_scenario(SCENARIOS / "scenario2_child.json")
    tr = transcribe(sc, PlannerOptions())
    data = StageData.from_transcription(tr)
    seeds = [s.controls for s in make_seeds(sc, tr.obstacles, 4)]
    compiled = StageProblem(tr.key)
    assert compiled.condense is not None
    # the same compiled stage functions, the QP condensed in numpy (as without a C compiler)
    monkeypatch.setattr(stage_sqp, "condense_kernel", lambda *args, **kwargs: None)
    numpy = StageProblem(tr.key)
    assert numpy.condense is None and all(not ws.qp._condenser.compiled for ws in numpy._workspaces)
    for controls in seeds:
        for level in (1, 2):
            c, _ = compiled.qp_at(data, controls, level, bound=1e3)
            p, _ = numpy.qp_at(data, controls, level, bound=1e3)
            for name in ("H", "g", "C", "lo", "hi"):
                a, b = getattr(c, name), getattr(p, name)
                finite = np.isfinite(b)
                assert np.array_equal(a[~finite], b[~finite]), name  # the same infinite bounds
                assert np.abs(a[finite] - b[finite]).max() <= 1e-12 * max(float(np.abs(b[finite]).max()), 1e-300), name
    sol_c, sol_n = compiled.level1(data, seeds[0]), numpy.level1(data, seeds[0])
    assert sol_c.status == sol_n.status
    assert sol_c.J1 == pytest.approx(sol_n.J1, rel=1e-8, abs=1e-9)
    assert np.abs(sol_c.controls - sol_n.controls).max() < 1e-6


def test_a_chain_of_other_sizes_is_refused_before_the_c_reads_it() -> None:
    A, H1, g1, gN, HN, JL = _random_chain(np.random.default_rng(6), 8, 4)
    with pytest.raises(ValueError, match=r"JL \(8, 3, 7\) \(want \(8, 4, 7\)\)"):
        Condenser(8, 4, condense_kernel())(A, H1, g1, gN, HN, JL[:, :3])
    with pytest.raises(ValueError, match="A"):
        Condenser(9, 4, condense_kernel())(A, H1, g1, gN, HN, JL)
