"""Re-score a finished `nnsph compare` folder with the current quality bars, from its JSON alone.

    python experiments/rescore_comparison.py DIR [DIR ...]

Each model's stored `ensemble` block (medians, spreads, noise floor, statuses) goes through
`nnsph.eval.bars.quality_bars` again; DIR/comparison.json and comparison.md are rewritten (the
strips are kept). Used when a bar is added, so that a comparison whose runs are gone is judged
by the same bars as a new one; the JSON records it under "rescored".
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

from nnsph.eval.bars import passes_all, quality_bars
from nnsph.eval.compare import comparison_markdown
from nnsph.io.atomic import write_json, write_text


def rescore(folder: Path) -> dict:
    result = json.loads((folder / "comparison.json").read_text())
    for entry in result["results"].values():
        for m in entry["models"].values():
            m["bars"] = quality_bars(m["ensemble"])
            m["passes_all"] = passes_all(m["bars"])
    result["rescored"] = "bars recomputed from the stored ensemble blocks by experiments/rescore_comparison.py"
    write_json(folder / "comparison.json", result)
    write_text(folder / "comparison.md", comparison_markdown(result))
    return result


def main() -> None:
    for arg in sys.argv[1:]:
        result = rescore(Path(arg))
        for name in result["models"]:
            passed = [sum(b["pass"] is True for b in e["models"][name]["bars"].values()) for e in result["results"].values()]
            n = len(next(iter(result["results"].values()))["models"][name]["bars"])
            print(f"{arg}: {name}: {'/'.join(map(str, passed))} of {n} each, {sum(passed)} in all")


if __name__ == "__main__":
    main()
