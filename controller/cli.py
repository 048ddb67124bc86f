"""``hil-design``: the whole attitude design from a parameter file to a gains file and report."""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

import numpy as np

DEFAULT_GAINS = "saucer_gains.json"


def report_text(doc: dict) -> str:
    """A readable report of a gains document."""
    k = np.asarray(doc["K"])
    lines = [
        "Saucer attitude design: robust mixed H2/H-infinity state feedback (paper eq. 28-31)",
        f"parameter file : {doc['params_file']}",
        f"vertices       : {doc['n_vertices']} (inertia, mass, vane effectiveness box)",
        f"solver         : {doc['solver']['name']} ({doc['solver']['status']}), mixed solve "
        f"{doc['solver']['solve_time_s']:.2f} s, whole design "
        f"{doc['solver']['total_design_time_s']:.1f} s",
        "",
        f"H-infinity level gamma_inf   : {doc['bounds']['gamma_inf']:.4f} "
        f"(LMI optimum of the box {doc['bounds']['hinf_optimum_lmi']:.4f}; Riccati optimum "
        f"of the nominal plant without pole region or gain bound "
        f"{doc['bounds']['hinf_optimum_riccati_nominal']:.4f})",
        f"H2 bound gamma2              : {doc['bounds']['gamma2']:.4f}",
        f"true H-infinity norm (worst) : {doc['true_norms']['hinf']:.4f}",
        f"true H2 norm (worst)         : {doc['true_norms']['h2']:.4f}",
        f"||K||                        : {doc['gain_norm']:.2f}",
        f"worst closed-loop real pole, design model  : "
        f"{max(doc['vertex_max_real_pole']):.3f} 1/s",
        f"worst closed-loop real pole, full model    : "
        f"{max(doc['full_loop_vertex_max_real_pole']):.3f} 1/s (servos, rotor lag included)",
        "",
        "K (u = K x, vane commands per state unit):",
        "            " + " ".join(f"{n:>10}" for n in doc["state_names"]),
    ]
    for name, row in zip(doc["input_names"], k, strict=True):
        lines.append(f"{name:>11} " + " ".join(f"{v:10.3f}" for v in row))
    poles = doc["poles"]
    pz = np.asarray(poles["real"]) + 1j * np.asarray(poles["imag"]) if isinstance(poles, dict) \
        else np.asarray(poles)
    lines.append("")
    lines.append("nominal closed-loop poles: " + ", ".join(
        f"{p.real:.2f}{p.imag:+.2f}j" for p in sorted(pz, key=lambda z: z.real)))
    lines.append(f"hover trim: throttle {doc['trim']['u'][0]:.4f}, vanes "
                 + ", ".join(f"{v:+.4f}" for v in doc["trim"]["u"][1:])
                 + f", rotor {doc['trim']['x'][13] * 60 / (2 * math.pi):.0f} rpm")
    pid = doc["pid_baseline"]
    lines.append(f"PID baseline: kp {np.round(pid['kp'], 3).tolist()}, ki "
                 f"{np.round(pid['ki'], 3).tolist()}, kd {np.round(pid['kd'], 3).tolist()}")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(
        prog="hil-design",
        description="Design the saucer's robust H2/H-infinity attitude controller by LMIs and "
                    "write the gains file (JSON) and a readable report.")
    ap.add_argument("--params", help="vehicle parameter file (TOML); default: the paper's")
    ap.add_argument("--out", default=DEFAULT_GAINS, help=f"gains file (default {DEFAULT_GAINS})")
    ap.add_argument("--report", help="report file (default: next to the gains file, .txt)")
    ap.add_argument("--nominal", action="store_true",
                    help="design on the nominal plant only (no uncertainty box)")
    ap.add_argument("--gamma-factor", type=float, help="gamma_inf / H-infinity optimum")
    ap.add_argument("--solver", default="CLARABEL", help="cvxpy solver (default CLARABEL)")
    ap.add_argument("--catalogue", metavar="PATH",
                    help="run catalogue (default $SAUCER_CATALOGUE or runs/catalogue.sqlite; "
                         "'off': none)")
    a = ap.parse_args(argv)

    from controller.design import DesignWeights, design_attitude, gains_document, write_json_atomic
    from controller.exceptions import SynthesisError
    from plant.params import ParameterError, load_params

    try:
        params = load_params(a.params)
    except (ParameterError, FileNotFoundError) as exc:
        print(f"hil-design: {exc}", file=sys.stderr)
        return 2
    w = DesignWeights() if a.gamma_factor is None else DesignWeights(gamma_factor=a.gamma_factor)
    try:
        d = design_attitude(params, w, robust=not a.nominal, solver=a.solver)
    except SynthesisError as exc:
        print(f"hil-design: synthesis failed: {exc}", file=sys.stderr)
        return 3
    doc = gains_document(d, params)
    write_json_atomic(a.out, doc)
    text = report_text(doc)
    rep = Path(a.report) if a.report else Path(a.out).with_suffix(".txt")
    rep.write_text(text + "\n")
    print(text)
    print(f"\nwrote {a.out} and {rep}")
    from ground_station.catalogue import design_figures, try_record_run

    try_record_run("hil-design", Path(a.out).absolute().parent, params_file=params.source_file,
                   gains_file=a.out, controller="h2hinf", figures=design_figures(doc),
                   catalogue=a.catalogue)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
