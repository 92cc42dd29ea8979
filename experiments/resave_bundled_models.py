"""Re-save the bundled model files in the current model-file format, weights unchanged.

    python experiments/resave_bundled_models.py

Loads nnsph/pretrained/<name>/model.pt (a format 1 file goes through
`nnsph.models.modelfile.migrate_v1`, whose notes are printed), drops metadata the format-2
contract has no place for (the gridnet's dummy normalisation), writes the file again with
`save_model`, checks that every tensor is bit-identical and prints the new SHA-256 for
metadata.json.
"""

from __future__ import annotations

import hashlib

import torch

from nnsph.models.modelfile import BUNDLED, bundled_model_path, load_model, save_model


def main() -> None:
    for name in BUNDLED:
        path = bundled_model_path(name)
        before = torch.load(path, map_location="cpu", weights_only=True)["state_dict"]
        loaded = load_model(path)
        for note in loaded.notes:
            print(f"{name}: {note}")
        meta = {k: v for k, v in loaded.meta.items() if k != "architecture"}
        if loaded.kind == "gridnet":
            meta.pop("normalization", None)
            meta["migrated"] = list(loaded.notes)
        save_model(path, loaded.net, meta)
        after = torch.load(path, map_location="cpu", weights_only=True)["state_dict"]
        assert before.keys() == after.keys() and all(torch.equal(before[k], after[k]) for k in before), name
        print(f"{name}: weights identical; sha256 {hashlib.sha256(path.read_bytes()).hexdigest()}")


if __name__ == "__main__":
    main()
