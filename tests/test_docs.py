"""The README and docs/history.md against the tree and the committed result JSON: every path the
"Where things are" table names exists, and every quality figure quoted is the one the JSON holds
(a rerun that changes a number fails here until the text follows)."""

from __future__ import annotations

import json
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
README = (ROOT / "README.md").read_text(encoding="utf-8")
HISTORY = (ROOT / "docs" / "history.md").read_text(encoding="utf-8")


def _json(rel: str) -> dict:
    return json.loads((ROOT / rel).read_text(encoding="utf-8"))


def _section(text: str, heading: str) -> str:
    return text.split(heading, 1)[1].split("\n#", 1)[0]


def _rows(text: str) -> dict[str, list[str]]:
    """First cell -> the other cells of every markdown table row in `text`."""
    out = {}
    for line in text.splitlines():
        if line.startswith("|") and not line.startswith("|---"):
            cells = [c.strip() for c in line.strip().strip("|").split("|")]
            out[cells[0]] = cells[1:]
    return out


def _near(quoted: str, value: float) -> bool:
    """Whether a quoted figure ("91.6%", "8.8e-4", "0.044", "23x") is `value` rounded to its last
    digit, to within half a unit of it (a percentage is 100 x value)."""
    q = quoted.strip().rstrip("x")
    if q.endswith("%"):
        q, value = q[:-1], 100 * value
    mantissa, _, exponent = q.lower().partition("e")
    decimals = len(mantissa.partition(".")[2])
    unit = 10.0 ** (int(exponent or 0) - decimals)
    return abs(float(q) - value) <= 0.5 * unit * (1 + 1e-9)


def test_where_things_are_names_only_paths_and_modules_that_exist():
    rows = [r for r in _section(README, "## Where things are").splitlines() if r.startswith("| `")]
    assert len(rows) >= 10
    named = set()
    for row in rows:
        first, second = [c.strip() for c in row.strip().strip("|").split("|")[:2]]
        places = re.findall(r"`([^`]+)`", first)
        for p in places:
            assert (ROOT / p).exists(), f"README 'Where things are' names {p}, which does not exist"
            named.add(p)
        folders = [p for p in places if p.endswith("/") and p.startswith("nnsph/")]
        for token in re.findall(r"`([^`]+)`", second):
            if "/" in token:
                assert (ROOT / token).exists(), f"README 'Where things are' names {token}, which does not exist"
            elif re.fullmatch(r"[a-z_0-9]+(\.py)?", token) and len(folders) == 1:
                name = token.removesuffix(".py")
                assert (ROOT / folders[0] / f"{name}.py").is_file() or (ROOT / folders[0] / name).is_dir(), \
                    f"README 'Where things are' names {token} in {folders[0]}, which has no such module"
    for p in ("nnsph/render.py", "nnsph/render_fields.py", "nnsph/demo.py", "nnsph/util/"):
        assert p in named, f"README 'Where things are' leaves out {p}"


# ---------------------------------------------------------------- single runs (full-scale reproduction)

MODELS = ("model1", "model2", "model3", "cnn")  # the table's columns: model 1, 2, 3, U-Net


def _eval(model: str, scene: str) -> dict:
    return _json(f"docs/reproduction/eval/{model}/{scene}/metrics.json")


SINGLE_ROWS = (  # row label prefix, scene, metric (None: the pair metric of the scene's metrics.json)
    ("dam break: front deviation from WCSPH", "dam_break", None, "front_deviation"),
    ("dam break: mean compression", "dam_break", "density_error_mean", None),
    ("resting fluid: rest speed, cells/s", "resting_fluid", "rest_speed", None),
    ("falling fluid: ejected fraction", "falling_fluid", "ejected_fraction", None),
)


@pytest.mark.parametrize("text", [README, HISTORY], ids=["README", "history"])
def test_the_single_run_table_quotes_the_reproduction_metrics(text):
    rows = _rows(text)
    for prefix, scene, run_metric, pair_metric in SINGLE_ROWS:
        label = next(k for k in rows if k.startswith(prefix))
        cells = rows[label][:4]
        for model, cell in zip(MODELS, cells):
            m = _eval(model, scene)
            value = m[pair_metric] if pair_metric else m["model"][run_metric]
            assert _near(cell, value), (label, model, cell, value)
        if run_metric:  # the label quotes WCSPH's value
            quoted = re.search(r"\(WCSPH ([^)]+)\)", label).group(1)
            ref = _eval("model3", scene)["reference"][run_metric]
            assert _near(quoted, ref), (label, quoted, ref)


# ---------------------------------------------------------------- ensembles (nnsph compare --ensemble 4)

LABELS = {"thesis model 3": "thesis", "model 1": "model1", "model 2": "model2", "U-Net": "cnn",
          "grid EOS": "grid_eos", "oracle": "oracle"}


def _passed(result: dict, model: str, scene: str) -> int:
    return sum(b["pass"] is True for b in result["results"][scene]["models"][model]["bars"].values())


def test_the_ensemble_table_quotes_comparison_json():
    res = _json("docs/comparison/comparison.json")
    section = _section(README, "### Ensemble results")
    rows = _rows(section)
    assert rows["model"] == res["scenes"]
    seen = set()
    for label, cells in rows.items():
        model = next((m for prefix, m in LABELS.items() if label.startswith(prefix)), None)
        if model is None:
            continue
        seen.add(model)
        assert [int(c) for c in cells] == [_passed(res, model, s) for s in res["scenes"]], label
    assert seen == set(res["models"])
    t = res["results"]["dam_break"]["models"]["thesis"]["ensemble"]
    fd = t["pair"]["front_deviation"]
    floor = res["results"]["dam_break"]["noise_floor"]["front_deviation"]
    text = " ".join(section.split())
    assert (f"front deviation {100 * fd['median']:.1f}% [{100 * fd['min']:.1f}%, {100 * fd['max']:.1f}%] against "
            f"WCSPH's member-to-member {100 * floor:.1f}%") in text
    settled, floor = t["pair"]["late_profile_y"]["median"], res["results"]["dam_break"]["noise_floor"]["late_profile_y"]
    assert f"along y {settled:.3f} of the mass misplaced (WCSPH's floor {floor:.3f})" in text
    volume = t["model"]["volume_error_mean"]["median"] / t["reference"]["volume_error_mean"]["median"]
    assert f"volume compression {volume:.0f}x WCSPH's" in text
    rest = res["results"]["resting_fluid"]["models"]["thesis"]["ensemble"]
    ej = rest["model"]["ejected_fraction"]
    assert (f"in the resting pool {100 * ej['median']:.0f}% [{100 * ej['min']:.0f}%, {100 * ej['max']:.0f}%] ejected "
            f"and a late speed of {rest['model']['late_speed']['median']:.1f} cells/s "
            f"(WCSPH {rest['reference']['late_speed']['median']:.3f})") in text


# ---------------------------------------------------------------- the learned grid simulator


def test_the_gridsim_bar_counts_and_speed_quote_their_json():
    res = _json("docs/gridsim/comparison/comparison.json")

    def total(model):
        return sum(_passed(res, model, s) for s in res["scenes"])

    n_bars = sum(len(res["results"][s]["models"]["gridsim"]["bars"]) for s in res["scenes"])
    quoted = f"{total('gridsim')} of {n_bars} bars against thesis model 3's {total('thesis')}"
    for where in (README, HISTORY):
        assert quoted in " ".join(where.split()), quoted
    seeds = sorted((total("gridsim_seed1"), total("gridsim_seed1_density")))
    assert f"a second training seed {seeds[0]}-{seeds[1]}" in README
    assert f"a projection-style output ({total('gridsim_pressure_s0')} and {total('gridsim_pressure_s1')} for two " \
           "seeds)" in README
    speed = {run["n_fluid"]: run["speedup"] for run in _json("docs/gridsim/speed.json")["runs"]}
    m = re.search(r"([\d.]+)-([\d.]+)x WCSPH's simulated seconds per wall second at 20k particles, "
                  r"([\d.]+)-([\d.]+)x at 512", README)
    lo20, hi20, lo512, hi512 = map(float, m.groups())
    assert lo20 <= round(speed[20022], 1) <= hi20 and lo512 <= round(speed[512], 1) <= hi512
    assert f"{speed[20022]:.0f}x WCSPH's speed at 20k particles" in README


def test_history_names_the_default_model_the_code_has():
    from nnsph.pressure.factory import DEFAULT, THESIS

    assert DEFAULT == THESIS
    text = " ".join(HISTORY.split())
    assert "until the learned grid simulator replaced it" not in text
    assert "`--model thesis`; the default of `--solver neural`" in text  # nnsph.pressure.factory.DEFAULT


def test_the_apic_table_quotes_its_comparison_json():
    res = _json("docs/apic/comparison/comparison.json")
    section = _section(README, "### The APIC grid fluid")
    lines = [line for line in section.splitlines() if line.startswith("|") and not line.startswith("|---")]
    row = [c.strip() for c in lines[1].strip().strip("|").split("|")]
    totals = {m: sum(_passed(res, m, s) for s in res["scenes"]) for m in res["models"]}
    everywhere = sum(_passed(res, "apic", s) == 12 for s in res["scenes"])
    assert row == [f"{totals['apic']} (all 12 on {everywhere} of {len(res['scenes'])} scenes)",
                   str(totals["grid_eos"]), str(totals["thesis"]), str(totals["gridsim"]), str(totals["oracle"])]
    assert f"{totals['apic']} of 96 bars" in README
