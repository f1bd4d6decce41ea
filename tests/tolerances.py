"""Every numerical tolerance of the test suite, in one table (as osqp-python's conftest).

Each entry says what it bounds and why it is that size.
"""

TOL = {
    # Closed forms against each other (same maths, different rounding): float64 noise.
    "closed_form": 1e-9,
    # numba kernels against the numpy kernels (the bound).
    "numba": 1e-9,
    # Brute force samples the path every ~1 mm: the sampled objective is above the exact optimum
    # by at most O(h²·‖W‖) with h the spacing; relative bound on the objective.
    "brute_force_rel": 1e-4,
    "brute_force_abs": 1e-6,
    # Exact ≤ alternating and monotone alternating, up to rounding of the objective.
    "objective_order": 1e-9,
    # Rigid motions of the scene: positions move with it to rounding of coordinates ~1e3 m.
    "rigid_motion": 1e-6,
    # λ → ∞ puts y on the path: distance bound at λ0 = 1e9 with Σ ~ 1 m².
    "on_path": 1e-6,
}
