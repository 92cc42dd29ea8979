"""Quality bars: is a model's ensemble a believable fluid, judged against WCSPH's own ensemble?

`docs/quality_bars.md` gives each bar with its reason and measurements. Every bar reads the
`ensemble` block of metrics.json (`nnsph.eval.ensemble.ensemble_block`): a model value is the
median over its members (pair metrics: over its member-k-vs-WCSPH-member-k pairs), a WCSPH
value the median over WCSPH's members, the noise floor the median over WCSPH member pairs.

A bar is {"value", "limit", "pass"}. pass is False when the model has no ratable value (every
member failed); None when it cannot be decided: a floor-relative bar with no floor (one
member) whose value lies above the absolute floor, the smallest the limit can be.
"""

from __future__ import annotations

import math

from nnsph.util.fmt import fmt_value  # the bars' cells (and callers) use the one formatter

FLOOR_FACTOR = 3.0  # time-mean pair metrics: within 3x WCSPH's noise floor ...
SHAPE_FACTOR = 3.0  # ... and the settled shape too (2x failed the oracle: docs/quality_bars.md)
# absolute floors where WCSPH's members barely differ (the resting pool): [mass fraction] or [cells];
# the centre of mass at 2 cells, not 1 (the oracle's is 1.0-1.5 cells off on the dam breaks)
ABSOLUTE_FLOOR = {"mass_profile_x": 0.08, "mass_profile_y": 0.08, "com_distance": 2.0,
                  "late_profile_x": 0.04, "late_profile_y": 0.04}
FLOOR_BARS = {"mass_profile_x": FLOOR_FACTOR, "mass_profile_y": FLOOR_FACTOR, "com_distance": FLOOR_FACTOR,
              "late_profile_x": SHAPE_FACTOR, "late_profile_y": SHAPE_FACTOR}
LATE_SPEED_FACTOR, LATE_SPEED_SLACK = 2.0, 0.05  # late_speed <= 2x WCSPH's + 0.05 cells/s
VOLUME_FACTOR, VOLUME_FLOOR = 2.0, 0.003  # volume_error_mean <= max(2x WCSPH's, 0.3%): docs/quality_bars.md
MIN_NN_DISTANCE = 0.5  # cells: nn_distance_q05 at least this
MAX_CLAMPED = 1e-3  # clamps per fluid particle-step
EJECTED_SLACK = 0.02  # ejected_fraction <= WCSPH's + 2 points
SPLASH_FACTOR, SPLASH_SLACK = 0.5, 0.01  # splash: ejected_fraction >= WCSPH's / 2 - 1 point

BAR_NAMES = (*FLOOR_BARS, "late_speed", "volume_error_mean", "nn_distance_q05", "clamped_fraction",
             "ejected_fraction", "splash", "status")
AT_LEAST = ("nn_distance_q05", "splash")  # bars that pass at or above their limit (the rest: at or below)


def _bar(value, limit, ok) -> dict:
    return {"value": value, "limit": limit, "pass": ok}


def _at_most(value, limit) -> dict:
    if value is None or limit is None or (isinstance(value, float) and math.isnan(value)):
        return _bar(value, limit, False if value is None else None)
    return _bar(value, limit, bool(value <= limit))


def _at_least(value, limit) -> dict:
    if value is None or limit is None or (isinstance(value, float) and math.isnan(value)):
        return _bar(value, limit, False if value is None else None)
    return _bar(value, limit, bool(value >= limit))


def quality_bars(ensemble: dict) -> dict[str, dict]:
    """{bar name: {"value", "limit", "pass"}} of one model on one scene, in BAR_NAMES order."""
    model, ref, pair, floor = ensemble["model"], ensemble["reference"], ensemble["pair"], ensemble["noise_floor"]
    bars = {}
    for name, factor in FLOOR_BARS.items():
        value, f, absolute = pair[name]["median"], floor.get(name), ABSOLUTE_FLOOR[name]
        if f is None:  # no floor: the limit is at least the absolute floor
            bars[name] = _bar(value, absolute, False if value is None else (True if value <= absolute else None))
        else:
            bars[name] = _at_most(value, max(factor * f, absolute))
    ref_speed = ref["late_speed"]["median"]
    bars["late_speed"] = _at_most(model["late_speed"]["median"],
                                  None if ref_speed is None else LATE_SPEED_FACTOR * ref_speed + LATE_SPEED_SLACK)
    ref_vol = ref["volume_error_mean"]["median"]
    bars["volume_error_mean"] = _at_most(model["volume_error_mean"]["median"],
                                         None if ref_vol is None else max(VOLUME_FACTOR * ref_vol, VOLUME_FLOOR))
    nn = model["nn_distance_q05"]["median"]
    bars["nn_distance_q05"] = _bar(nn, MIN_NN_DISTANCE, False if nn is None else bool(nn >= MIN_NN_DISTANCE))
    bars["clamped_fraction"] = _at_most(model["clamped_fraction"]["median"], MAX_CLAMPED)
    ref_ej = ref["ejected_fraction"]["median"]
    bars["ejected_fraction"] = _at_most(model["ejected_fraction"]["median"],
                                        None if ref_ej is None else ref_ej + EJECTED_SLACK)
    # the same share from below: a dam break that never splashes is not WCSPH's (docs/quality_bars.md)
    bars["splash"] = _at_least(model["ejected_fraction"]["median"],
                               None if ref_ej is None else max(SPLASH_FACTOR * ref_ej - SPLASH_SLACK, 0.0))
    statuses = ensemble["status"]["model"]
    failed = [s for s in statuses if s != "ok"]
    value = "ok" if not failed else f"{len(failed)} of {len(statuses)} member(s) failed: {failed[0]}"
    bars["status"] = _bar(value, "ok", not failed)
    return bars


def passes_all(bars: dict[str, dict]) -> bool | None:
    """True if every bar passes, False if one fails, None if none fails but one is undecided."""
    results = [b["pass"] for b in bars.values()]
    if any(r is False for r in results):
        return False
    return None if any(r is None for r in results) else True


def bar_cell(bar: dict) -> str:
    """A bar as a table cell: "pass (value vs limit)", "FAIL (...)" or "? (...)" when undecided."""
    verdict = {True: "pass", False: "FAIL", None: "?"}[bar["pass"]]
    return f"{verdict} ({fmt_value(bar['value'])} vs {fmt_value(bar['limit'])})"

