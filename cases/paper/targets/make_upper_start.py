"""The start wave of the joint fit on the other branch: the second travelling wave of
the mu0 = 0.5 material on a bed at h_stop (32.3 deg), on the joint fit's wave mesh.

    python cases/paper/targets/make_upper_start.py

On a bed at h_stop this material has two waves (docs/results/joint_fit.md, "How the
wave evaluations were checked"): the one of ``wave_start_mu05.npz`` moved onto that bed (excess mass
~422 d^2, the "lower" branch) and a heavier one (~738 d^2, the "upper" branch).  They
lie on one family in the excess mass (the bed free): from the lower wave the bed falls
below h_stop as the mass grows, the family folds (~1345 d^2) and comes back with the
bed rising to h_stop again.  This script follows that family by pseudo-arclength from
the lower wave, past its fold, until the bed is back at h_stop, solves the wave there
with the bed fixed at h_stop, and writes it to ``wave_start_mu05_upper.npz`` (a
``wave.npz``: rho, h, speed, h_bed, x_col, s_lev).  About a minute.
"""

from __future__ import annotations

from pathlib import Path

from pft_fem import Material, Scales
from pft_fem.avalanche.observers import save_npz
from pft_fem.calibration.wave_model import WaveMesh, WaveModel, h_stop_of
from pft_fem.travelling.continuation import continue_family

HERE = Path(__file__).parent
START = Material(rho_star=0.6, A=5.5, delta0=0.6, u=2.7, mu0=0.5)
SLOPE = 0.633


def main(mesh: WaveMesh | None = None, out: Path = HERE / "wave_start_mu05_upper.npz"):
    mesh = mesh or WaveMesh()
    wm = WaveModel.from_file(HERE / "wave_start_mu05.npz", SLOPE, START, mesh=mesh)
    lower = wm.solve(SLOPE, "given_h_bed_over_h_stop", 1.0, START, Scales())
    P = {"slope": SLOPE, **START.as_dict(), **Scales().as_dict()}
    hs = h_stop_of(P)
    mass = lower.measures(mesh.threshold)["excess_mass"]
    twp = wm.new_problem(P, "excess_mass", mass)
    w0 = twp.solve(twp.start_from(lower.rho, lower.h, lower.speed, lower.h_bed))
    seen = {"fold": False, "last": w0}

    def leaves(w):
        if seen["fold"] and w.h_bed >= hs:
            return "the bed is back at h_stop"
        return None

    def on_point(pt):
        seen["fold"] = seen["fold"] or pt.fold_before
        seen["last"] = pt.wave

    fam = continue_family(twp, w0, "excess_mass", ds=0.1, steps=200, direction=1.0,
                          ds_max=0.4, leaves=leaves, on_point=on_point)
    if not seen["fold"] or not fam.stopped.startswith("stopped after"):
        raise SystemExit(f"the family did not come back to h_stop: {fam.stopped}")
    last = seen["last"]
    twh = wm.new_problem(P, "h_bed")
    twh.set_parameters(h_bed=hs)
    upper = twh.solve(twh.start_from(last.rho, last.h, last.speed), maxiter=30)
    m = upper.measures(mesh.threshold)
    print(f"lower wave: excess mass {mass:.1f}, speed {lower.speed:.8f}; family folds at "
          f"excess mass {max(p.parameter for p in fam.points):.1f}; upper wave on the bed "
          f"at h_stop: excess mass {m['excess_mass']:.1f}, speed {upper.speed:.8f}, h_max "
          f"{m['h_max']:.3f}")
    save_npz(out, **upper.arrays())
    return lower, upper


if __name__ == "__main__":
    main()
