"""The LMI synthesis against published plants and a second implementation (python-control).

SGC97 and COMPleib HE1 (tests/reference_plants.py) have known state-feedback optima: the
H-infinity level by Riccati bisection, the H2 cost by the LQR Riccati equation, and, at an
H-infinity level just above the LQR gain's own norm, the exact mixed optimum is the LQR cost.
python-control's ``hinfsyn`` (SLICOT SB10AD through slycot) gives a second opinion on the
H-infinity level, here and on the saucer's nominal design plant.
"""

from __future__ import annotations

import numpy as np
import pytest

from controller.norms import hinf_norm
from controller.references import h2_optimal_cost, hinf_optimal_level, lqr_h2_gain
from controller.synthesis import h2_state_feedback, hinf_state_feedback, mixed_h2_hinf
from tests.reference_plants import REFERENCE_PLANTS

ct = pytest.importorskip("control")
slycot = pytest.importorskip("slycot")

#: Measurement noise of the full-state "output" handed to hinfsyn (it needs D21 of full row
#: rank); the output-feedback optimum tends to the state-feedback one as it goes to zero.
MEASUREMENT_NOISE = 1e-4


def _hinf(p: dict, **kw):
    return hinf_state_feedback(p["A"], p["Bi"], p["B2"], p["Ci"], None, p["Di"], **kw)


def _mixed(p: dict, gamma: float, **kw):
    return mixed_h2_hinf(p["A"], p["B2"], Bw_inf=p["Bi"], Cz_inf=p["Ci"], Dzu_inf=p["Di"],
                         Bw_h2=p["B2w"], Cz_h2=p["C2"], Dzu_h2=p["D2"], gamma_inf=gamma, **kw)


def _full_state_plant(A, B1, B2, C1, D12) -> ct.StateSpace:
    """P with inputs (w, n, u), outputs (z, y = x + eps n)."""
    n, nw, m, nz = A.shape[0], B1.shape[1], B2.shape[1], C1.shape[0]
    B = np.hstack([B1, np.zeros((n, n)), B2])
    C = np.vstack([C1, np.eye(n)])
    D = np.zeros((nz + n, nw + n + m))
    D[:nz, nw + n:] = D12
    D[nz:, nw:nw + n] = MEASUREMENT_NOISE * np.eye(n)
    return ct.ss(A, B, C, D)


@pytest.mark.parametrize("name", list(REFERENCE_PLANTS))
@pytest.mark.parametrize("lyapunov", ["common", "vertex"])
def test_optima_match_riccati_to_a_tenth_of_a_percent(name: str, lyapunov: str) -> None:
    p = REFERENCE_PLANTS[name]()
    g_opt = hinf_optimal_level(p["A"], p["Bi"], p["B2"], p["Ci"], p["Di"])
    h2_opt = h2_optimal_cost(p["A"], p["B2w"], p["B2"], p["C2"], p["D2"])
    h = _hinf(p, lyapunov=lyapunov)
    assert g_opt * (1 - 1e-6) <= h.gamma_inf_bound <= g_opt * 1.001
    assert h.status == "optimal"
    h2 = h2_state_feedback(p["A"], p["B2w"], p["B2"], p["C2"], p["D2"], lyapunov=lyapunov)
    assert h2_opt * (1 - 1e-6) <= h2.gamma2_bound <= h2_opt * 1.001
    assert h2.status == "optimal"


@pytest.mark.parametrize("name", list(REFERENCE_PLANTS))
def test_vertex_form_closes_the_mixed_gap_to_the_lqr_cost(name: str) -> None:
    p = REFERENCE_PLANTS[name]()
    K_lqr, cost = lqr_h2_gain(p["A"], p["B2w"], p["B2"], p["C2"], p["D2"])
    gamma = 1.001 * hinf_norm(p["A"] + p["B2"] @ K_lqr, p["Bi"], p["Ci"] + p["Di"] @ K_lqr)
    common = _mixed(p, gamma)
    vertex = _mixed(p, gamma, lyapunov="vertex")
    gap_common = 100.0 * (common.gamma2_bound / cost - 1.0)
    gap_vertex = 100.0 * (vertex.gamma2_bound / cost - 1.0)
    print(f"{name}: mixed H2 bound at gamma_inf = 1.001 x the LQR gain's norm: common "
          f"{gap_common:.1f} % above the LQR cost, vertex {gap_vertex:.1f} % "
          f"({vertex.solves} solves); true H2 of the gains {100 * (common.h2_norm / cost - 1):.1f}"
          f" % and {100 * (vertex.h2_norm / cost - 1):.1f} %")
    assert gap_common > 10.0  # the shared Lyapunov matrix: the conservatism measured in issue 17
    assert gap_vertex < 5.0
    assert vertex.common_bound == pytest.approx(common.gamma2_bound, rel=1e-6)
    for res in (common, vertex):
        assert res.status == "optimal"
        assert res.gamma2_bound >= cost * (1 - 1e-6)  # no bound beats the exact optimum
        assert res.hinf_norm < gamma
        assert cost * (1 - 1e-6) <= res.h2_norm <= res.gamma2_bound * (1 + 1e-4)


def _sb10ad_level(A, B1, B2, C1, D12) -> float:
    """The level of SB10AD, the routine hinfsyn wraps, by bisection only (hinfsyn's default
    also scans down to zero, seconds per plant), from a level every LQR gain meets."""
    P = _full_state_plant(A, B1, B2, C1, D12)
    n, m = A.shape[0], B2.shape[1]
    K_lqr, _ = lqr_h2_gain(A, B1, B2, C1, D12)
    start = 4.0 * hinf_norm(A + B2 @ K_lqr, B1, C1 + D12 @ K_lqr)
    return float(slycot.sb10ad(n, P.B.shape[1], P.C.shape[0], m, n, start, P.A, P.B, P.C, P.D,
                               job=1, gtol=1e-7)[0])


def test_hinfsyn_agrees_on_the_hinf_level_of_sgc97() -> None:
    p = REFERENCE_PLANTS["SGC97"]()
    args = (p["A"], p["Bi"], p["B2"], p["Ci"], p["Di"])
    _, _, gam, _ = ct.hinfsyn(_full_state_plant(*args), p["A"].shape[0], p["B2"].shape[1])
    ric = hinf_optimal_level(*args)
    assert gam >= ric * (1 - 1e-6)  # output feedback cannot beat state feedback
    assert gam == pytest.approx(ric, rel=2e-3)
    assert _hinf(p).gamma_inf_bound == pytest.approx(gam, rel=2e-3)
    assert _sb10ad_level(*args) == pytest.approx(gam, rel=1e-4)


def test_sb10ad_agrees_on_the_hinf_level_of_he1() -> None:
    p = REFERENCE_PLANTS["HE1"]()
    args = (p["A"], p["Bi"], p["B2"], p["Ci"], p["Di"])
    gam = _sb10ad_level(*args)
    assert gam >= hinf_optimal_level(*args) * (1 - 1e-6)
    assert gam == pytest.approx(hinf_optimal_level(*args), rel=2e-3)
    assert _hinf(p).gamma_inf_bound == pytest.approx(gam, rel=2e-3)


def test_hinfsyn_agrees_on_the_saucer_nominal_plant() -> None:
    from controller.design import DesignWeights, design_model, generalized_plant
    from plant.params import load_params

    g = generalized_plant(design_model(load_params()), DesignWeights())
    args = (g["A"], g["Bw_inf"], g["B2"], g["Cz_inf"], g["Dzu_inf"])
    gam = _sb10ad_level(*args)
    ric = hinf_optimal_level(*args)
    lmi = hinf_state_feedback(args[0], args[1], args[2], args[3], None, args[4])
    assert gam >= ric * (1 - 1e-6)
    assert gam == pytest.approx(ric, rel=2e-3)
    assert lmi.gamma_inf_bound == pytest.approx(gam, rel=2e-3)
    assert lmi.status == "optimal"
