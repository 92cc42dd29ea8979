"""Hydrostatic validation: a resting pool; pressure against depth vs rho0 g d, and stillness.

Pressure snapshots carry sound waves, so pressures are averaged over the last `--average`
seconds. Target: within 5% of rho0 g d away from the free surface (depth > 3 cells, down to
the floor), and the fluid stays at rest (mean speed over the second half of the run).

    python validation/hydrostatic.py [--seconds 10] [--average 3] [--out validation/results]
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from nnsph.run import simulate
from nnsph.scene.config import load_scene


def run(seconds: float, average: float, progress: bool = True) -> dict:
    scene = load_scene("resting_fluid", [f"time.frames={int(seconds * 30) + 1}"])
    res = simulate(scene, progress=progress)
    if not res.ok:
        raise SystemExit(f"hydrostatic run failed: {res.status}")
    tr = res.trajectory
    fl = tr.kinds == 0
    sel = tr.times >= tr.times[-1] - average
    y = tr.positions[sel][:, fl, 1]
    p = tr.pressures[sel][:, fl]
    top = scene.fluid_height() + scene.domain.wall * scene.dx      # free surface at rest, length units
    g = abs(scene.physics.gravity[1])
    rho0 = scene.physics.rest_density
    depth = top - y
    # bin by depth (one bin per cell row), average over particles and frames
    bins = np.arange(0.0, depth.max() + 1.0, 1.0)
    idx = np.digitize(depth.ravel(), bins) - 1
    p_mean = np.bincount(idx, weights=p.ravel(), minlength=len(bins)) / np.maximum(np.bincount(idx, minlength=len(bins)), 1)
    d_mean = np.bincount(idx, weights=depth.ravel(), minlength=len(bins)) / np.maximum(np.bincount(idx, minlength=len(bins)), 1)
    ok = (d_mean > 3.0) & (np.bincount(idx, minlength=len(bins)) > 0)
    p_ref = rho0 * g * d_mean
    rel = np.abs(p_mean[ok] - p_ref[ok]) / p_ref[ok]
    speed = np.linalg.norm(tr.velocities[:, fl], axis=-1).mean(axis=1)
    half = tr.times >= tr.times[-1] / 2
    return {"depth": d_mean[ok].tolist(), "p": p_mean[ok].tolist(), "p_ref": p_ref[ok].tolist(),

            "max_rel_error": float(rel.max()), "mean_rel_error": float(rel.mean()),
            "rest_speed": float(speed[half].mean()), "speed": speed.tolist(), "times": tr.times.tolist()}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument("--average", type=float, default=3.0)
    ap.add_argument("--out", default="validation/results")
    a = ap.parse_args()
    r = run(a.seconds, a.average)
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax, bx) = plt.subplots(1, 2, figsize=(9, 3.8), dpi=110)
    ax.plot(np.array(r["p_ref"]) / 1e3, r["depth"], "k--", label="rho0 g d")
    ax.plot(np.array(r["p"]) / 1e3, r["depth"], "o", ms=3, label=f"WCSPH, mean of last {a.average:g} s")

    ax.invert_yaxis()
    ax.set_xlabel("pressure [kPa]")
    ax.set_ylabel("depth d [cells]")
    ax.set_title(f"max rel. error {100 * r['max_rel_error']:.1f}% (d > 3)")
    ax.legend(fontsize=8)
    bx.semilogy(r["times"], np.maximum(r["speed"], 1e-6))
    bx.set_xlabel("t [s]")
    bx.set_ylabel("mean speed [cells/s]")
    bx.set_title(f"rest speed (2nd half) {r['rest_speed']:.3g}")
    fig.tight_layout()
    fig.savefig(out / "hydrostatic.png")
    (out / "hydrostatic.json").write_text(json.dumps({k: r[k] for k in ("max_rel_error", "mean_rel_error", "rest_speed")}, indent=1))
    print(f"hydrostatic pressure: max rel. error {100 * r['max_rel_error']:.2f}% below 3 cells depth "
          f"(target 5%) -> {'PASS' if r['max_rel_error'] <= 0.05 else 'FAIL'}; "
          f"mean speed over the second half {r['rest_speed']:.4f} cells/s")
    print(f"wrote {out / 'hydrostatic.png'}")


if __name__ == "__main__":
    main()
