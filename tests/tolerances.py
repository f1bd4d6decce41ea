"""Every numerical tolerance of the test suite, in one table (as osqp-python's conftest).

Each entry says what it bounds and why it is that size. Relative entries end in ``_rel``, absolute
ones in ``_abs`` (metres unless said otherwise); the unsuffixed ones serve as both.
"""

TOL: dict[str, float] = {
    # -- rounding ---------------------------------------------------------------------------
    # The same formula or closed form computed twice, or a batch against one call each
    # (float64 rounding of values of order one to a hundred).
    "rounding": 1e-12,
    # Closed forms against each other (same maths, different order of operations), and
    # coordinates computed two ways: float64 noise on values of tens of metres.
    "closed_form": 1e-9,
    # y_t from its own g_t and λ_t with Σ_t of condition 1e11 (inside us_core.inputs' limits)
    # and λ_tΣ_t ~ 5e12, against a long-double reference [m]: g + (I + λΣ)⁻¹(μ − g) is good
    # to ~1e-7 m there; (I + λΣ)⁻¹(μ + λΣg), whose λΣg swamps μ, was 0.6 mm off.
    "ill_conditioned_abs": 1e-6,
    # numba kernels against the numpy kernels.
    "numba": 1e-9,
    # -- us_core ----------------------------------------------------------------------------
    # Brute force samples the path every ~1 mm: the sampled objective is above the exact optimum
    # by at most O(h²·‖W‖) with h the spacing; relative bound on the objective.
    "brute_force_rel": 1e-4,
    "brute_force_abs": 1e-6,
    # The same for a squared Mahalanobis distance [m²] sampled every 2 mm with ‖W‖ ~ 10.
    "brute_force_sq_abs": 1e-5,
    # A compatibility score exp(−D²/2) from D² minimised over a 1 mm sampling of G, relative.
    "sampled_score_rel": 1e-3,
    # A score that must vanish: an actor 50 m from the path with Σ = I.
    "vanishing_score": 1e-100,
    # Exact ≤ alternating and monotone alternating, up to rounding of the objective.
    "objective_order": 1e-9,
    # Rigid motions of the scene: positions move with it to rounding of coordinates ~1e3 m;
    # objectives relative, and absolute near zero.
    "rigid_motion": 1e-6,
    "rigid_objective_abs": 1e-8,
    # λ → ∞ puts y on the path: distance bound at λ0 = 1e9 with Σ ~ 1 m².
    "on_path": 1e-6,
    # A point set narrower than this [m] is no path (GoalPath merges closer points).
    "degenerate_abs": 1e-6,
    # -- formulations -------------------------------------------------------------------------
    # w = 0: J against the sum of the exact per-waypoint optima (CONTRACT §3), relative.
    "exact_sum_rel": 1e-6,
    # ... and never above the alternating method's sum, up to rounding of the sums.
    "order_rel": 1e-9,
    # With smoothness: back-ends against each other (OSQP-based ones stop at eps 1e-5 before
    # their exact polish, cvxpy's Clarabel at 1e-10), relative.
    "agree_rel": 1e-5,
    # The global J against each heuristic's: SCIP solves to a relative gap of 1e-9 and the
    # chosen assignment is re-solved exactly, so only rounding remains.
    "global_rel": 1e-7,
    # The reassignment loop: J per round non-increasing up to rounding, relative.
    "monotone_rel": 1e-12,
    # Turn radius: measured curvature ≤ (1/R)·(1 + 1 %), CONTRACT §3.
    "curvature_rel": 1e-2,
    # J with a turn radius ≥ the unconstrained J, up to solver tolerance, relative.
    "turn_order_rel": 1e-6,
    # The turn-radius family (tests/formulations/test_turn_radius_family.py): the share of
    # results that must pass the check with a solution status (issue 9: ≥ 98 %) ...
    "family_pass_share": 0.98,
    # ... the convex mode's J against the NLP's where both pass: within 5 % (issue 9) on this
    # share of the scenes (both are local methods; measured 196 of 200 at H = 30, the other
    # four in another local optimum, up to 3× the NLP's J) ...
    "family_gap_rel": 5e-2,
    "family_gap_share": 0.97,
    # ... and the median gap (measured 2e-4: the convex rows use R·(1 + 0.2 %)).
    "family_gap_median_rel": 2e-3,
    # The R-free loops of two exact back-ends (banded, osqp polished by banded's kernel)
    # against each other, relative (rounding of the same optimum).
    "exact_loop_rel": 1e-9,
    # ... and their convex turn-radius modes (the same steps after it): J equal to this,
    # relative, on this share of the family's runs (measured 199 of 200 at H = 30 with
    # numba; the numpy loop 196: the steps are nonconvex, and the start's rounding sends a
    # few to another local optimum).
    "convex_same_rel": 1e-6,
    "convex_same_share": 0.97,
    # The compiled step of the convex turn-radius mode (tests/formulations/test_turn_step.py)
    # against Clarabel's on the same step (both stop at 1e-7 relative): its rows met within
    # this share of their scale, relative ...
    "turn_step_feas_rel": 1e-6,
    # ... its J never above Clarabel's by more than this, relative (measured 2.3e-7) ...
    "turn_step_rel": 1e-6,
    # ... and the same x [m] (measured 1.3e-3 on these steps: Clarabel stops at 1e-7 on flat
    # optima, where a small change of J moves x far).
    "turn_step_x_abs": 2e-3,
    # The kernel's Cholesky in the row envelope against numpy's dense one, relative to the
    # largest entry (float64 rounding of sums of ≤ 180 terms).
    "turn_envelope_rel": 1e-10,
    # The compiled rows of a convex turn step against numpy's: the turn rows' bounds θ ∓ Δ
    # [rad] (libm's asin/atan2 against numpy's, an ulp or two of |θ|, |Δ| ≤ π; measured
    # 8.9e-16); every other entry is equal.
    "turn_rows_abs": 1e-14,
    # casadi's NLP from multipliers estimated at its start (nlp_duals) against the same NLP
    # from none: IPOPT stops at tol 1e-8 on its scaled problem either way; J relative
    # (measured 3.7e-8 on 120 runs of the turn family at H = 60) and the prefix [m]
    # (measured 2.4e-5).
    "nlp_warm_rel": 1e-6,
    "nlp_warm_abs": 1e-3,
    # Plug-in constraints at the returned arrays [m] (solver feasibility tolerance).
    "plugin_abs": 1e-6,
    # The build module's assembled QP against the formula, relative (float64 rounding of the
    # constants, ~|μ|²·‖Σ⁻¹‖ in the local frame), and absolute near J = 0.
    "build_rel": 1e-10,
    "build_abs": 1e-9,
    # J recomputed from the arrays against the back-end's own objective, relative to max(1, J):
    # the QP form ½xᵀPx + qᵀx + c cancels constants of order |μ|²‖Σ⁻¹‖ (local frame), and an
    # interior-point solver's objective refers to its iterate before τ is clipped to [0, 1].
    "objective_error": 1e-9,
    # The exact monotone DP's certificate (w = 0): its bound in vertex form is lowered only by
    # rounding of the size ε·H·J plus the coordinates' (measured gap 4.5e-12 at J = 0.02 beside
    # segments of 170 m, where the c0 + c1·τ + c2·τ² form's allowance gave 1.3e-8), relative.
    "dp_gap_rel": 1e-10,
    # Residual checks of a solution: τ bounds and goal points on their segments [m].
    "feasible_abs": 1e-7,
    # A scene whose exact τ's are all inside (0, 1) by at least this (a test's precondition).
    "interior_abs": 1e-6,
    # The projections as the assignment: J with g_t = Π_G(y_t) is never above J, relative.
    "assignment_rel": 1e-9,
    # Two exact solves of the same QP (updated vs fresh, exact polish vs dense solve) [m].
    "solution_abs": 1e-8,
    # The interior-point reference of the polish tests: Clarabel's gap and feasibility
    # tolerances.
    "reference_solver": 1e-10,
    # Exact polish against that reference, relative J.
    "reference_rel": 1e-8,
    # Gradient at the polished point (stationarity, bound signs), relative to ‖q‖∞.
    "kkt_rel": 1e-7,
    # Rotating and translating the scene by up to 5e4 m: J relative, positions [m].
    "rigid_rel": 1e-7,
    "rigid_abs": 1e-6,
    # SCIP's lower bound against J: its feasibility tolerance (1e-6) on the cone constraints.
    "scip_rel": 1e-5,
    # A strict improvement of J must beat this, relative.
    "improve_rel": 1e-6,
    # The turn-radius check on a sampled circle (float64 rounding of sin and chords).
    "circle_rel": 1e-8,
    # -- the banded back-end ------------------------------------------------------------------
    # Its J against osqp's (exactly polished) and cvxpy's (Clarabel at 1e-10) on the same
    # scenes, and against the exact monotone DP: both sides exact, relative (issue target).
    "banded_rel": 1e-9,
    # The dense gradient of the QP at its solution (stationarity, bound and pair signs),
    # relative to the QP's largest entry: an exact solve leaves rounding only.
    "banded_kkt_rel": 1e-9,
    # -- the exact monotone optimum (formulations.monotone) -----------------------------------
    # The same optimum by two exact routes (the DP's value and J recomputed from the arrays, or
    # the per-waypoint exact optimum when it is monotone, or a back-end's QP from the DP's
    # assignment): float64 rounding, relative.
    "dp_exact_rel": 1e-9,
    # ... and the floor of that comparison for cvxpy, which has no exact polish: Clarabel stops
    # at an absolute duality gap of 1e-10 (formulations.cvxpy_), which a J of 1e-6 shows.
    "clarabel_abs": 1e-10,
    # Positions of two exact routes, relative to the scene's coordinate scale (|x| ~ 1e3 m).
    "dp_prefix_rel": 1e-9,
    # Exact J ≤ the brute force's J, up to rounding of the brute force's sums, relative.
    "dp_brute_order_rel": 1e-9,
    # Largest spacing of the brute force's σ grid [m]; its J is within the bound computed from
    # this spacing (see test_monotone._grid_bound).
    "dp_grid_step": 1e-3,
    # Goal points on their segments and the arcs recomputed [m].
    "dp_feasible_abs": 1e-9,
    # The compiled dynamic program against the numpy one: J relative, τ's absolute.
    "dp_numba": 1e-12,
    # Monotone order of a solution [m]: steps back of the arcs, from the anchor's (the anchor's
    # arc comes from a projection, so its rounding differs from that of the goal points').
    "order_abs": 1e-9,
    # -- the kinematic predictor (compare.predictors) ----------------------------------------
    # Closed form against a fine numerical integration (Simpson on 0.5 ms steps, 6 s).
    "closed_form_m": 1e-6,
    # UT against Monte Carlo (200 000 samples; the sampling error of a covariance is
    # ~sqrt(2/N) = 0.3 %). Small uncertainty: the CTRA map is nearly linear over the sigma
    # points, the UT matches to the sampling error. Moderate uncertainty (σ_ψ = 0.03 rad,
    # σ_ω = 0.05 rad/s, 8 m/s): the UT misses by 0.7 % at 2 s and 2.9 % at 6 s (measured).
    "ut_small_rel": 0.01,
    "ut_moderate_rel_2s": 0.02,
    "ut_moderate_rel": 0.05,
    # Root mean square deviation of the calibration table from its targets (measured 0.081 on
    # the default suite, 0.088 held out).
    "calibration_rms": 0.12,
}
