"""Dam-break validation against Koshizuka & Oka (1996) and Martin & Moyce (1952).

A column of width L and height 2L at the left wall of a 4L-wide tank is released at t = 0.
Front position Z = x_front / L against T = t sqrt(2 g / L) is compared with
`validation/reference/dam_break_front.csv` (copied from the project's reference data, sources
in its README). Prints the max relative deviation from Koshizuka & Oka over T in [0, 3]
(target: within 10%) and writes a plot. The default L = 16 is the column of the bundled
`dam_break` scene (thesis Figure 5.3), the resolution every training set is generated at.

    python validation/dam_break.py [--L 16] [--boundary no_slip|free_slip] [--out validation/results]
    python validation/dam_break.py --sweep 16,20,25,30     # resolution study -> dam_break_sweep.{json,md}

The sweep reports, per column width L (cells), the max deviation over T in [0, 3] from
Koshizuka & Oka and from both Martin & Moyce experiments (their points up to T = 3).
"""

from __future__ import annotations

import argparse
import csv
import json
import math
from pathlib import Path

import numpy as np

from nnsph.run import simulate
from nnsph.scene.config import scene_from_dict

REFERENCE = Path(__file__).parent / "reference" / "dam_break_front.csv"


def load_reference() -> dict[str, np.ndarray]:
    rows: dict[str, list] = {}
    with REFERENCE.open() as f:
        for r in csv.DictReader(f):
            rows.setdefault(r["source"], []).append((float(r["T"]), float(r["Z"])))
    return {k: np.array(v) for k, v in rows.items()}


def front_series(L: int, boundary: str = "no_slip", viscosity: float = 0.08, fps: float = 60.0,
                 T_end: float = 3.2, wall: int = 1, progress: bool = True, dt: float | str = 0.001,
                 hydrostatic: bool = False):
    """Run the dam break; return (T, Z) arrays of the nondimensional front position."""
    g = 9.81
    t_end = T_end / math.sqrt(2 * g / L)
    frames = int(math.ceil(t_end * fps)) + 1
    scene = scene_from_dict({
        "name": f"dam_break_validation_L{L}",
        "domain": {"cells": [4 * L + 2 * wall, int(2.5 * L) + 2 * wall], "cell_size": 1.0, "wall": wall},
        "fluid": [{"min": [wall, wall], "max": [wall + L, wall + 2 * L], "hydrostatic": hydrostatic}],
        "physics": {"viscosity": viscosity, "boundary": boundary},
        "time": {"dt": dt, "frames": frames, "fps": fps},
    })
    res = simulate(scene, progress=progress)
    if not res.ok:
        raise SystemExit(f"dam break validation run failed: {res.status}")
    tr = res.trajectory
    fl = tr.kinds == 0
    front = tr.positions[:, fl, 0].max(axis=1) + 0.5 * scene.dx - wall * scene.dx  # from the wall surface
    return tr.times * math.sqrt(2 * g / L), front / (L * scene.dx), res


def max_deviation(T, Z, ref: np.ndarray, T_max: float = 3.0) -> float:
    sel = ref[:, 0] <= T_max
    Zi = np.interp(ref[sel, 0], T, Z)
    return float(np.max(np.abs(Zi - ref[sel, 1]) / ref[sel, 1]))


def sweep(Ls: list[int], out: Path, boundary: str = "no_slip") -> list[dict]:
    """Max deviations from every reference series for each column width L; writes json + md."""
    ref = load_reference()
    rows = []
    for L in Ls:
        T, Z, res = front_series(L, boundary, progress=True)
        row = {"L": L, "particles": int((res.trajectory.kinds == 0).sum()),
               **{k: max_deviation(T, Z, v) for k, v in ref.items()}}
        rows.append(row)
        print(f"L = {L}: " + ", ".join(f"{k} {100 * row[k]:.1f}%" for k in ref), flush=True)
    names = list(ref)
    md = ["| L (cells) | fluid particles | " + " | ".join(n.replace("_", " ") for n in names) + " |",
          "|---|---|" + "---|" * len(names)]
    md += [f"| {r['L']} | {r['particles']} | " + " | ".join(f"{100 * r[n]:.1f}%" for n in names) + " |" for r in rows]
    out.mkdir(parents=True, exist_ok=True)
    (out / "dam_break_sweep.json").write_text(json.dumps({"boundary": boundary, "T_max": 3.0, "rows": rows}, indent=1))
    (out / "dam_break_sweep.md").write_text("Max relative front deviation over T in [0, 3] "
                                            f"(`python validation/dam_break.py --sweep`, {boundary} walls)\n\n"
                                            + "\n".join(md) + "\n")
    print("\n".join(md))
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--L", type=int, default=16,
                    help="column width in cells (default: the bundled dam_break's column, thesis 64 x 64 grid)")
    ap.add_argument("--boundary", default="no_slip", choices=["no_slip", "free_slip"])
    ap.add_argument("--dt", default="0.001", help='time step [s] or "auto" (CFL from the sound speed)')
    ap.add_argument("--hydrostatic", action="store_true",
                    help="start the column compressed to hydrostatic equilibrium (default: uncompressed, as the "
                         "bundled scenes; measured: 7.7%% instead of 7.6%% at L = 16, 11.2%% instead of 10.4%% at L = 25)")
    ap.add_argument("--out", default="validation/results")
    ap.add_argument("--sweep", default=None, help="comma-separated column widths: a resolution study instead")
    a = ap.parse_args()
    if a.sweep:
        sweep([int(v) for v in a.sweep.split(",")], Path(a.out), a.boundary)
        return
    ref = load_reference()
    T, Z, res = front_series(a.L, a.boundary, dt=a.dt if a.dt == "auto" else float(a.dt), hydrostatic=a.hydrostatic)
    dev = max_deviation(T, Z, ref["koshizuka_oka_1996"])
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5, 4), dpi=120)
    ax.plot(T, Z, "k-", label=f"nnsph WCSPH (L = {a.L} cells, {a.boundary})")
    marks = {"koshizuka_oka_1996": "o", "martin_moyce_1952_a2.25in": "s", "martin_moyce_1952_a1.125in": "^"}
    for k, v in ref.items():
        ax.plot(v[:, 0], v[:, 1], marks.get(k, "x"), mfc="none", label=k.replace("_", " "))
    ax.set_xlim(0, 3.5)
    ax.set_ylim(0.9, 4.2)
    ax.set_xlabel("T = t sqrt(2g/L)")
    ax.set_ylabel("Z = x_front / L")
    ax.set_title(f"Dam break front; max dev. vs Koshizuka & Oka = {100 * dev:.1f}%")
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(out / "dam_break_front.png")
    (out / "dam_break.json").write_text(json.dumps({"L": a.L, "boundary": a.boundary, "hydrostatic_start": a.hydrostatic,
                                                    "max_rel_deviation_koshizuka_T0_3": dev,
                                                    "steps_per_s": res.steps_per_s}, indent=1))
    print(f"max relative deviation from Koshizuka & Oka over T in [0, 3]: {100 * dev:.1f}% "
          f"(target 10%) -> {'PASS' if dev <= 0.10 else 'FAIL'}")
    print(f"wrote {out / 'dam_break_front.png'}")


if __name__ == "__main__":
    main()
