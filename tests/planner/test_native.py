"""The compiled severity kernels (planner.native) against the SX assembly of the same NLP."""

from __future__ import annotations

import shutil

import casadi as ca
import numpy as np
import pytest

from planner import PlannerOptions, plan
from planner.formulation.transcription import transcribe
from planner.runtime.problem_cache import ProblemCache
from planner.search.seeds import make_seeds
from planner.solvers.node_grid import CompiledProblem
from planner.solvers.node_solve import local_solve, resimulate
from tests.conftest import street

OBSTACLES = [
    {"id": "car", "kind": "car", "position": [15.0, 0.5], "heading": 0.3},
    {"id": "ped", "kind": "pedestrian", "position": [12.0, 2.0], "heading": -1.5708, "speed": 1.0},
]

needs_compiler = pytest.mark.skipif(
    not (shutil.which("cc") or shutil.which("gcc")), reason="no C compiler: the SX fallback is what runs"
)


@needs_compiler
def test_compiled_nlp_functions_equal_the_sx_ones() -> None:
    sc = street(OBSTACLES)
    opts = PlannerOptions()
    tr = transcribe(sc, opts)
    compiled = CompiledProblem(tr.key, kernel="auto")
    symbolic = CompiledProblem(tr.key, kernel="sx")
    assert (compiled.kernel, symbolic.kernel) == ("c", "sx")
    p = compiled.pack(tr.params, (1.0, 0.3, 0.2), 0.7)
    rng = np.random.default_rng(3)
    w = resimulate(compiled, tr, make_seeds(sc, tr.obstacles)[1].controls)
    w = w + rng.normal(scale=0.05, size=w.size)  # off the dynamics, so every term is active
    lam_g = rng.normal(size=compiled.n_g)
    with compiled.checkout(60) as sc_c, symbolic.checkout(60) as sc_s:
        for name in ("nlp_f", "nlp_g", "nlp_grad_f", "nlp_jac_g", "nlp_hess_l"):
            args = {"x": w, "p": p}
            if name == "nlp_hess_l":
                args.update(lam_f=0.8, lam_g=lam_g)
            out_c = sc_c.get_function(name).call(args)
            out_s = sc_s.get_function(name).call(args)
            assert set(out_c) == set(out_s)
            for k in out_s:
                a, b = ca.densify(out_c[k]).full(), ca.densify(out_s[k]).full()
                assert a.shape == b.shape, (name, k)
                np.testing.assert_allclose(a, b, rtol=1e-9, atol=1e-9 * max(1.0, np.abs(b).max()), err_msg=name)


@needs_compiler
def test_compiled_and_sx_solves_agree() -> None:
    sc = street(OBSTACLES)
    opts = PlannerOptions()
    tr = transcribe(sc, opts)
    results = []
    for kernel in ("auto", "sx"):
        prob = CompiledProblem(tr.key, kernel=kernel)
        p = prob.pack(tr.params, (1.0, opts.regularisation, opts.regularisation))
        w0 = resimulate(prob, tr, make_seeds(sc, tr.obstacles)[0].controls)
        results.append(local_solve(prob, tr, p, w0, tr.ubg, 60.0))
    a, b = results
    assert a.iterations == b.iterations
    assert a.J1 == pytest.approx(b.J1, rel=1e-6)


def test_sx_fallback_is_chosen_by_the_options() -> None:
    opts = PlannerOptions(kernel="sx")
    tr = transcribe(street(OBSTACLES[:1]), opts)
    assert ProblemCache().get(tr.key, opts).kernel == "sx"
    assert plan(street(OBSTACLES[:1]), options=opts, cache=ProblemCache()).info["kernel"] == "sx"
