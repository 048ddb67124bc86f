"""Benchmark of the LMI synthesis library on a seeded 12-state hover-like plant.

Run ``python bench/bench_synthesis.py`` (add ``--small`` for a 4-state toy size).  Prints the
CPU, the solve time of the H-infinity, H2, mixed and polytopic (4-vertex) designs, and the gap of
each H-infinity bound to the Riccati optimum in percent.  `run(small)` returns the same figures
as a dictionary so that a test suite can call it on the tiny size.
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np

if __package__ in (None, ""):
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from controller.references import h2_optimal_cost, hinf_optimal_level  # noqa: E402
from controller.synthesis import (  # noqa: E402
    box_corners,
    h2_state_feedback,
    hinf_state_feedback,
    mixed_h2_hinf,
)

GRAVITY = 9.81  # m/s^2


def hover_plant(
    inv_mass: float = 1.0 / 1.6,
    inv_inertia_scale: float = 1.0,
    *,
    seed: int = 12,
    small: bool = False,
) -> dict[str, np.ndarray]:
    """Linearised hover model resembling the saucer, with seeded small aerodynamic couplings.

    States (12): position NED (m), velocity (m/s), roll/pitch/yaw (rad), body rates (rad/s).
    Inputs (4): thrust change (N), roll/pitch/yaw vane moments (N m).  Disturbances (6): force
    (N) and moment (N m).  With ``small`` the model is the 4-state roll axis only.
    The matrices are affine in `inv_mass` (1/kg) and `inv_inertia_scale` (nominal 1) so that the
    corners of a box in these parameters span the uncertainty polytope.
    """
    rng = np.random.default_rng(seed)
    inertia = np.array([0.031, 0.033, 0.052])  # kg m^2, saucer-like
    inv_j = inv_inertia_scale / inertia
    if small:
        # roll axis: y, vy, phi, p ; input roll moment and thrust-free; disturbance force, moment
        A = np.zeros((4, 4))
        A[0, 1] = 1.0
        A[1, 2] = GRAVITY
        A[1, 1] = -0.1
        A[2, 3] = 1.0
        A[3, 3] = -0.2
        B2 = np.array([[0.0], [0.0], [0.0], [inv_j[0]]])
        B1 = np.array([[0.0, 0.0], [inv_mass, 0.0], [0.0, 0.0], [0.0, inv_j[0]]])
        q = np.array([1.0, 0.5, 2.0, 0.2])
        r = np.array([1.0])
    else:
        A = np.zeros((12, 12))
        A[0:3, 3:6] = np.eye(3)
        A[3, 7] = -GRAVITY  # pitch tilts the thrust forward (NED, FRD)
        A[4, 6] = GRAVITY
        A[6:9, 9:12] = np.eye(3)
        A[3:6, 3:6] = -np.diag([0.12, 0.12, 0.3]) + 0.02 * rng.standard_normal((3, 3))
        A[9:12, 9:12] = -np.diag([0.2, 0.2, 0.4]) + 0.05 * rng.standard_normal((3, 3))
        A[9:12, 3:6] = 0.05 * rng.standard_normal((3, 3))  # velocity-to-moment (duct) coupling
        B2 = np.zeros((12, 4))
        B2[5, 0] = -inv_mass
        B2[9:12, 1:4] = np.diag(inv_j) @ (np.eye(3) + 0.05 * rng.standard_normal((3, 3)))
        B1 = np.zeros((12, 6))
        B1[3:6, 0:3] = inv_mass * np.eye(3)
        B1[9:12, 3:6] = np.diag(inv_j)
        q = np.array([1.0, 1.0, 1.5, 0.5, 0.5, 0.5, 2.0, 2.0, 1.0, 0.2, 0.2, 0.2])
        r = np.array([0.1, 1.0, 1.0, 1.0])
    n, m = B2.shape
    C1 = np.vstack([np.diag(q), np.zeros((m, n))])
    D12 = np.vstack([np.zeros((n, m)), np.diag(r)])
    return {"A": A, "B1": B1, "B2": B2, "C1": C1, "D12": D12}


def cpu_description() -> str:
    """CPU model and logical core count of this machine."""
    model = platform.processor() or "unknown CPU"
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                model = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return f"{model}, {os.cpu_count()} logical cores"


def run(small: bool = False) -> dict[str, float | int | str]:
    """Solve the four designs and return their figures.

    Parameters
    ----------
    small : bool
        Use the 4-state roll-axis plant instead of the 12-state hover plant.

    Returns
    -------
    dict
        ``n_states``, ``cpu``, ``*_solve_s`` (wall-clock solve times including cvxpy's
        compilation, s), ``*_solver_s`` (time inside Clarabel, s), ``*_gap_pct`` (gap of
        each H-infinity bound to the Riccati optimum, %), the optimal levels and the H2 figures.
    """
    p = hover_plant(small=small)
    A, B1, B2, C1, D12 = p["A"], p["B1"], p["B2"], p["C1"], p["D12"]
    out: dict[str, float | int | str] = {"n_states": A.shape[0], "cpu": cpu_description()}

    t0 = time.perf_counter()
    g_opt = hinf_optimal_level(A, B1, B2, C1, D12)
    out["riccati_bisection_s"] = time.perf_counter() - t0
    out["hinf_riccati_optimum"] = g_opt
    out["h2_lqr_optimum"] = h2_optimal_cost(A, B1, B2, C1, D12)

    hinf = hinf_state_feedback(A, B1, B2, C1, None, D12)
    out["hinf_solve_s"] = hinf.solve_time
    out["hinf_solver_s"] = hinf.solver_time
    out["hinf_bound"] = hinf.gamma_inf_bound
    out["hinf_gap_pct"] = 100.0 * (hinf.gamma_inf_bound / g_opt - 1.0)

    h2 = h2_state_feedback(A, B1, B2, C1, D12)
    out["h2_solve_s"] = h2.solve_time
    out["h2_solver_s"] = h2.solver_time
    out["h2_bound"] = h2.gamma2_bound
    out["h2_gap_pct"] = 100.0 * (h2.gamma2_bound / out["h2_lqr_optimum"] - 1.0)

    gamma_inf = 1.05 * g_opt
    mixed = mixed_h2_hinf(
        A,
        B2,
        Bw_inf=B1,
        Cz_inf=C1,
        Dzu_inf=D12,
        Bw_h2=B1,
        Cz_h2=C1,
        Dzu_h2=D12,
        gamma_inf=gamma_inf,
    )
    out["mixed_solve_s"] = mixed.solve_time
    out["mixed_solver_s"] = mixed.solver_time
    out["mixed_gamma_inf"] = gamma_inf
    out["mixed_gap_pct"] = 100.0 * (gamma_inf / g_opt - 1.0)
    out["mixed_true_hinf"] = mixed.hinf_norm
    out["mixed_h2_bound"] = mixed.gamma2_bound
    paper = mixed_h2_hinf(
        A,
        B2,
        Bw_inf=B1,
        Cz_inf=C1,
        Dzu_inf=D12,
        Bw_h2=B1,
        Cz_h2=C1,
        Dzu_h2=D12,
        gamma_inf=gamma_inf,
        hinf_scaling=gamma_inf,
    )
    out["mixed_paper_scaling_h2_bound"] = paper.gamma2_bound
    searched = mixed_h2_hinf(
        A,
        B2,
        Bw_inf=B1,
        Cz_inf=C1,
        Dzu_inf=D12,
        Bw_h2=B1,
        Cz_h2=C1,
        Dzu_h2=D12,
        gamma_inf=gamma_inf,
        hinf_scaling="search",
    )
    out["mixed_search_solve_s"] = searched.solve_time
    out["mixed_search_h2_bound"] = searched.gamma2_bound
    out["mixed_search_scaling"] = searched.hinf_scaling

    corners = box_corners(
        {"inv_mass": (1 / (1.1 * 1.6), 1 / (0.9 * 1.6)), "inv_inertia_scale": (1 / 1.2, 1 / 0.8)}
    )
    plants = [hover_plant(**c, small=small) for c in corners]
    poly = hinf_state_feedback(
        [q["A"] for q in plants],
        [q["B1"] for q in plants],
        [q["B2"] for q in plants],
        C1,
        None,
        D12,
    )
    vertex_opt = max(
        hinf_optimal_level(q["A"], q["B1"], q["B2"], q["C1"], q["D12"]) for q in plants
    )
    out["polytopic_vertices"] = len(plants)
    out["polytopic_solve_s"] = poly.solve_time
    out["polytopic_solver_s"] = poly.solver_time
    out["polytopic_bound"] = poly.gamma_inf_bound
    out["polytopic_worst_vertex_optimum"] = vertex_opt
    out["polytopic_gap_pct"] = 100.0 * (poly.gamma_inf_bound / vertex_opt - 1.0)
    out.update(saucer_design(small))
    return out


def saucer_design(small: bool = False) -> dict[str, float]:
    """The saucer's own attitude design (controller/design.py) at its weights: the mixed
    design's solve time, nominal and over the 8-vertex box, and its H-infinity gaps."""
    from controller.design import DesignWeights, design_attitude, design_model, generalized_plant

    params = __import__("plant.params", fromlist=["load_params"]).load_params()
    w = DesignWeights()
    g = generalized_plant(design_model(params), w)
    ric = hinf_optimal_level(g["A"], g["Bw_inf"], g["B2"], g["Cz_inf"], g["Dzu_inf"])
    free = hinf_state_feedback(g["A"], g["Bw_inf"], g["B2"], g["Cz_inf"], None, g["Dzu_inf"])
    res = {"saucer_riccati_hinf_optimum": ric,
           "saucer_lmi_hinf_optimum_unconstrained": free.gamma_inf_bound,
           "saucer_lmi_vs_riccati_gap_pct": 100.0 * (free.gamma_inf_bound / ric - 1.0)}
    nominal = design_attitude(params, w, robust=False)
    res["saucer_mixed_nominal_solve_s"] = nominal.result.solve_time
    res["saucer_mixed_nominal_gamma_inf"] = nominal.gamma_inf
    res["saucer_mixed_nominal_gap_to_riccati_pct"] = 100.0 * (nominal.gamma_inf / ric - 1.0)
    if not small:
        robust = design_attitude(params, w, robust=True)
        res["saucer_mixed_robust_solve_s"] = robust.result.solve_time
        res["saucer_design_robust_total_s"] = robust.total_time
        res["saucer_mixed_robust_gamma_inf"] = robust.gamma_inf
        res["saucer_mixed_robust_gap_to_riccati_pct"] = 100.0 * (robust.gamma_inf / ric - 1.0)
    return res


def main(argv: list[str] | None = None) -> int:
    """Command-line entry point: print the figures."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--small", action="store_true", help="4-state toy plant")
    args = parser.parse_args(argv)
    fig = run(small=args.small)
    print(f"CPU: {fig['cpu']}")
    print(f"plant: {fig['n_states']} states (hover-like, seeded)")
    print(
        f"Riccati H-inf optimum {fig['hinf_riccati_optimum']:.6g} "
        f"(bisection {fig['riccati_bisection_s']:.3f} s), LQR H2 optimum "
        f"{fig['h2_lqr_optimum']:.6g}"
    )
    rows = [
        (
            "H-inf (min gamma)",
            "hinf_solve_s",
            f"bound {fig['hinf_bound']:.6g}",
            fig["hinf_gap_pct"],
        ),
        (
            "H2 (min trace Z)",
            "h2_solve_s",
            f"bound {fig['h2_bound']:.6g} ({fig['h2_gap_pct']:+.4f} % vs LQR)",
            None,
        ),
        (
            "mixed H2/H-inf",
            "mixed_solve_s",
            f"gamma_inf {fig['mixed_gamma_inf']:.6g}, true "
            f"{fig['mixed_true_hinf']:.6g}, H2 bound {fig['mixed_h2_bound']:.6g} "
            f"(eq. 30 scaling: {fig['mixed_paper_scaling_h2_bound']:.6g})",
            fig["mixed_gap_pct"],
        ),
        (
            "mixed, beta search",
            "mixed_search_solve_s",
            f"H2 bound {fig['mixed_search_h2_bound']:.6g} at beta "
            f"{fig['mixed_search_scaling']:.4g}",
            fig["mixed_gap_pct"],
        ),
        (
            f"polytopic H-inf ({fig['polytopic_vertices']} vertices)",
            "polytopic_solve_s",
            f"bound {fig['polytopic_bound']:.6g} vs worst-vertex optimum "
            f"{fig['polytopic_worst_vertex_optimum']:.6g}",
            fig["polytopic_gap_pct"],
        ),
    ]
    print("saucer attitude design (9 states, controller/design.py weights):")
    print(f"  Riccati H-inf optimum {fig['saucer_riccati_hinf_optimum']:.6g}; LMI optimum "
          f"without region/gain bound {fig['saucer_lmi_hinf_optimum_unconstrained']:.6g} "
          f"({fig['saucer_lmi_vs_riccati_gap_pct']:+.4f} %)")
    print(f"  mixed, nominal plant : {fig['saucer_mixed_nominal_solve_s']:.3f} s (target <= 1 s),"
          f" gamma_inf {fig['saucer_mixed_nominal_gamma_inf']:.4g} = "
          f"{fig['saucer_mixed_nominal_gap_to_riccati_pct']:+.1f} % above the Riccati optimum "
          "(pole region and gain bound)")
    if "saucer_mixed_robust_solve_s" in fig:
        print(f"  mixed, 8-vertex box  : {fig['saucer_mixed_robust_solve_s']:.3f} s (whole "
              f"design {fig['saucer_design_robust_total_s']:.1f} s), gamma_inf "
              f"{fig['saucer_mixed_robust_gamma_inf']:.4g} = "
              f"{fig['saucer_mixed_robust_gap_to_riccati_pct']:+.1f} % above")
    for name, key, detail, gap in rows:
        gap_text = "" if gap is None else f", H-inf gap to Riccati {gap:+.4f} %"
        inner = key.replace("_solve_s", "_solver_s")
        solver = f" (solver {fig[inner]:.3f} s)" if inner in fig else ""
        print(f"{name:32s} {fig[key]:7.3f} s{solver}  {detail}{gap_text}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
