"""Numerical settings of the planner (not part of the scenario): frozen dataclasses, a leaf module."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np

Method = Literal["global", "multistart"]
LocalSolverName = Literal["stages", "ipopt"]

IPOPT_DEFAULTS: dict[str, Any] = {
    "print_level": 0,
    "sb": "yes",
    "tol": 1e-7,
    "constr_viol_tol": 1e-7,
    "acceptable_tol": 1e-4,
    "acceptable_iter": 5,
    "max_iter": 200,
    "mu_strategy": "adaptive",
    "linear_solver": "mumps",
}
"""IPOPT's options for the node grid (:mod:`planner.solvers.node_grid`); :attr:`PlannerOptions.ipopt`
overrides them one by one."""


@dataclass(frozen=True)
class GlobalStageOptions:
    """Settings of the global stage (:func:`planner.search.global_stage.global_stage`)."""

    beam_segments: int = 9
    """Stretches of the horizon with their own steering command (:func:`planner.search._beam.beam_search`)."""
    beam_levels: int = 5
    """Steering commands per stretch, evenly spread over the admissible range."""
    accel_fractions: tuple[float, ...] = (1.0,)
    """Acceleration families: these fractions of a_min and of a_max (eq. 13), and zero."""
    accel_switches: tuple[float, ...] = (1 / 3, 1 / 2)
    """Further families that brake fully until this fraction of the horizon and then hold the speed
    or accelerate fully: constant accelerations alone miss the streets whose answer is to brake for
    a moment and then keep the speed through a gap (tests/data/random_street_405.json, _406.json)."""
    beam_width: int = 100
    """Paths kept per acceleration family after each stretch (distinct state cells)."""
    bin_lateral: float = 0.5
    """[m] cell size of the lateral offset from the initial line (paths in one cell are merged)."""
    bin_heading: float = 0.08
    """[rad] cell size of the heading."""
    bin_steering: float = 0.1
    """[rad] cell size of the steering angle."""
    polish_rounds: int = 2
    """Rounds of the local pattern search on the best distinct profiles (:func:`planner.search._polish.polish`)."""
    polish_profiles: int = 4
    """Profiles polished: the best one of each of the best classes (distinct paths), so that the
    classes compete with their best profiles, not with where the grid's levels happen to fall."""
    polish_random: int = 4
    """Random neighbours per profile and round (besides the 12 structured ones)."""
    seeds: bool = True
    """Include the manoeuvre seeds of :mod:`planner.search.seeds`."""
    keep_per_class: int = 2
    """Best profiles kept of each manoeuvre class."""
    max_classes: int = 8
    """Classes returned (the best ones by their best J1)."""
    classify_top: int = 160
    """Only the best this many profiles are classified (the classes of worse ones cannot make the cut)."""
    min_separation: float = 0.5
    """[m] a profile is kept only if its path leaves every kept one by more than this somewhere
    (classes that differ only in whether a far obstacle counts as passed are then not kept twice)."""
    sample_spacing: float = 0.35
    """Largest ego travel [m] between two samples of the J1 quadrature."""
    samples_per_feature: float = 8.0
    """At least this many samples across the narrowest obstacle."""
    max_substeps: int = 12
    """M up to which the no-tunnelling rule's M is used as is (as :attr:`PlannerOptions.max_substeps`)."""
    kernel: str = "auto"
    """Roll-outs, severity sums and the road test as compiled C (:mod:`planner.search.global_kernel`,
    :mod:`planner.search.road_kernel`; "auto": when a C compiler works) or in numpy ("numpy", or
    "sx" as :attr:`planner.PlannerOptions.kernel` says for no compiled code); the same numbers up to
    rounding, the same best profile."""
    kernel_cache: str | None = None
    """Cache root of the compiled kernels (:func:`planner.native.cache_dir`; None: ``~/.cache/csplan``)."""
    extra_profiles: np.ndarray | None = field(default=None, compare=False)
    """Optional (P, N, 2) controls evaluated as well (e.g. the previous plan's)."""
    cache_wait_s: float = field(default=5.0, compare=False)
    """How long a call waits for the ego's stage cache while another plan's call holds it [s]; past
    it the call runs without the cache.  Concurrent plans of one ego (a room, a sweep) then share it
    instead of each running cold; the answer is the same either way."""


@dataclass(frozen=True)
class PlannerOptions:
    """Numerical settings of :func:`planner.plan` and :func:`planner.follow`."""

    method: Method = "global"
    """"global": a batched global stage evaluates thousands of control profiles and only the best
    profile of each of the most promising manoeuvre classes is refined by a local solve.
    "multistart": the first planner, a two-phase multi-start over the manoeuvre seeds of
    :mod:`planner.search.seeds` (kept for comparison in ``bench/``)."""
    local_solver: LocalSolverName = "stages"
    """method "global": "stages", the N-stage Gauss–Newton SQP of :mod:`planner.solvers.stage_sqp`; or
    "ipopt", IPOPT on the first planner's node grid (method "multistart" always uses that)."""
    time_budget_s: float = 10.0
    """Wall time for one plan [s]; past it the best plan found so far is returned (best_effort)."""
    workers: int = 2
    """Processes for the level-1 local solves: the plan's own thread and up to ``workers - 1`` of
    the planner's helper processes (:mod:`planner.runtime.parallel`; the stage SQP's Python holds the GIL,
    so threads would not help).  Method "multistart" runs its IPOPT solves on this many threads
    (CasADi releases the GIL while IPOPT runs).  The plan is the same for every value."""
    refine_classes: int = 3
    """method "global": the best profiles of this many of the global stage's best classes are
    refined to convergence."""
    screen_classes: int = 8
    """method "global": the best profiles of the further classes up to this many (those within 3x
    the best profile's J1) are screened by a few local iterations each, and go on to their minima
    where they then beat the best one.  The stage's coarse profiles rank the classes only roughly,
    so the global minimum can come from a class beyond the first few
    (tests/data/red_road_squeeze.json, scenarios/stress/road_oncoming_narrow.json)."""
    global_stage: GlobalStageOptions | None = None
    """method "global": the settings of the global stage (None: its defaults)."""
    max_seeds: int = 12
    """method "multistart": the number of manoeuvre seeds."""
    warm_starts: int = 4
    """A re-plan with ``previous`` restarts from this many of its distinct local minima."""
    warm_iterations: int = 15
    """Iterations a warm restart may take in the first phase of the search."""
    screen_iterations: int = 10
    """method "multistart": iterations a cold start may take in the first phase of the search."""
    refine_best: int = 2
    """method "multistart": this many of the best distinct unfinished starts are solved to convergence."""
    level2_iterations: int = 80
    """Iterations of level 2 on the stage solver; past them IPOPT on the node grid finishes it.
    Where J1* is at the floor and a tight gap leaves little room, the SQP needs many iterations, and
    handing level 2 to IPOPT costs more than letting the SQP finish within this cap."""
    follow_iterations: int = 5
    """:func:`planner.follow`: iterations of the single warm local solve of a live drag."""
    sample_spacing: float = 0.35
    """Largest ego travel [m] between two samples of the J1 quadrature (chooses M)."""
    samples_per_feature: float = 8.0
    """At least this many samples across the narrowest obstacle (no tunnelling)."""
    max_substeps: int = 12
    """M up to which the no-tunnelling rule's M is used as is
    (:func:`planner.formulation.evaluate.quadrature_substeps`); where a fast or thin obstacle asks for
    more it is raised to the next of ``SUBSTEP_BUCKETS`` up to the hard bound ``SUBSTEP_BOUND`` (32),
    and where even that is not enough the plan's message says so."""
    epsilon_floor: float = 1e-6
    """Absolute floor of epsilon in units of the J1 scale (C_ref^2 V_ref^2 dt)."""
    regularisation: float = 1e-4
    """Weight of the steering/acceleration terms that break ties where the leading cost is flat."""
    keep_zero_severity: bool = False
    """Keep obstacles whose C is 0 in the problem (their slots stay; sweeps over C need that so the
    compiled problem stays the same across the grid); by default they are pruned."""
    kernel: Literal["auto", "sx"] = "auto"
    """Compiled code or none: "auto" compiles the severity integrand with its derivatives, the stage
    QP's condensing and the global stage's kernels (road test included) as C when a C compiler works
    (faster); "sx" evaluates the integrand on CasADi's SX machine and the rest in numpy (the same
    numbers up to rounding)."""
    kernel_cache: str | None = None
    """Folder of the compiled kernels (None: ``~/.cache/csplan``); the service sets it from
    ``CSPLAN_CACHE_DIR``."""
    ipopt: dict[str, Any] = field(default_factory=dict)
    """IPOPT options over :data:`IPOPT_DEFAULTS` (the node grid's solves)."""
