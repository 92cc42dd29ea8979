"""Copy a gridsim model file with run-time options changed (ablations without retraining).

    python experiments/gridsim_variant.py MODEL_DIR OUT_DIR corrector_iterations=0 [flip=0.5 ...]

Only the run-time keys of `nnsph.gridsim.spec.GridSimSpec.with_runtime` may change; the copy
records the change in meta["variant"].
"""

from __future__ import annotations

import json
import sys

import torch

from nnsph.gridsim.spec import GridSimSpec
from nnsph.io.atomic import torch_save
from nnsph.models.modelfile import _resolve


def main() -> None:
    src, dst, *items = sys.argv[1:]
    payload = torch.load(_resolve(src), map_location="cpu", weights_only=True)
    changes = {k: json.loads(v) for k, v in (item.split("=", 1) for item in items)}
    spec = GridSimSpec.from_json(payload["meta"]["feature_spec"]).with_runtime(**changes)
    payload["meta"] = {**payload["meta"], "feature_spec": spec.to_json(), "variant": changes, "variant_of": str(src)}
    out = _resolve(dst, saving=True)
    out.parent.mkdir(parents=True, exist_ok=True)
    print(torch_save(payload, out))


if __name__ == "__main__":
    main()
