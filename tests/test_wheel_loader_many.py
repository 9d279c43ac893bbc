"""A smaller copy of studies/wheel_loader_many.py (24 uncertain quantities: pin tolerances, masses, a payload
mass and centre of gravity correlated through [correlation], a KL rack-stop force): the sparse chaos (OMP) mean
and std inside the 95 % intervals of a seeded Monte Carlo at the impact times, on a shorter window with fewer
KL modes and runs. The full study's numbers are in the script's comparison.md. Eight values are checked, so the
intervals are simultaneous 95 % ones (Bonferroni: each at 1 - 0.05/8; an exact surrogate would miss about one in
twenty pointwise 95 % intervals by chance)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from loader_studies import run as run_study_file, study_variant

IMPACT = (26.78, 26.8)
OUTPUTS = ["FBx", "tilt_force"]


def small_study(tmp: Path, fmu: Path, method: dict[str, object]) -> Path:
    return study_variant("wheel_loader_many.toml", tmp, fmu, method, OUTPUTS,
                         {"start": 26.74, "stop": 26.82, "modes": 6}, "many")


def run(path: Path):
    study, _, stats = run_study_file(path)
    return study, stats


def at(stats, name: str, output: str) -> np.ndarray:
    idx = [int(np.argmin(np.abs(stats["time"].values - t))) for t in IMPACT]
    return stats[name].sel(output=output).values[idx]


def test_sparse_chaos_of_24_inputs_inside_the_montecarlo_intervals(reference_fmus, tmp_path):
    fmu = reference_fmus / "WheelLoader.fmu"
    study, pce = run(small_study(tmp_path, fmu, {"name": "collocation", "solver": "omp", "points": 90,
                                                 "order": 3, "rule": "sobol"}))
    assert len(study.uncertain) == 24 and pce.sizes["germ"] == 23 + 6   # 23 scalars + 6 KL modes
    checks = 2 * len(OUTPUTS) * len(IMPACT)
    _, mc = run(small_study(tmp_path, fmu, {"name": "montecarlo", "runs": 400, "seed": 7,
                                            "confidence": 1.0 - 0.05 / checks}))
    assert pce.attrs["n_ok"] == 90 and mc.attrs["n_ok"] == 400
    assert pce.attrs["solver"] == "omp"
    for out in OUTPUTS:
        assert at(pce, "loo_error", out).max() < 1e-2
        for name in ("mean", "std"):
            value = at(pce, name, out)
            low, high = at(mc, f"{name}_ci_low", out), at(mc, f"{name}_ci_high", out)
            assert ((low <= value) & (value <= high)).all(), (out, name, value, low, high)
    # the dependent inputs are said
    assert "payload_mass" in pce.attrs.get("sobol_note", "")


def test_morris_finds_the_b_pin_blind_to_the_frame_side_pins(reference_fmus, tmp_path):
    """Screening of the same 24 quantities (2 trajectories). For the prescribed bucket motion the B-pin force
    follows from the bucket and tilt-link free bodies alone, so the cylinders' pins C, D, H, F, the A-pin's x
    and the lift arm's mass cannot move FBx, and the tilt force (the lever's free body as well) cannot see the
    lift side (C, D, the arm's mass): their mu* is round-off (measured 1e-15 ... 3e-11 of the largest), while
    the rack stop, the payload and the link pin K move both, and the tilt cylinder's frame pin H the tilt force."""
    _, morris = run(small_study(tmp_path, reference_fmus / "WheelLoader.fmu",
                                {"name": "morris", "trajectories": 2, "seed": 3}))
    star = morris["morris_mu_star"].max(dim="time")
    rel = star / star.max(dim="variable")

    def of(output: str, variable: str) -> float:
        return float(rel.sel(output=output, variable=variable))

    for blind in ("C_x", "C_y", "D_x", "D_y", "H_x", "H_y", "F_x", "A_x", "arm_mass"):
        assert of("FBx", blind) < 1e-8, blind
    for blind in ("C_x", "C_y", "D_x", "D_y", "arm_mass"):
        assert of("tilt_force", blind) < 1e-8, blind
    for seen in ("rack_stop", "payload_mass", "K_x"):
        assert of("FBx", seen) > 0.05 and of("tilt_force", seen) > 0.05, seen
    assert of("tilt_force", "H_y") > 1e-3
