"""Refit an exported model's `body_range` (the body-plausibility rule's training range and the body
keeper's mean shape, engine/plausibility.py and engine/steer.py) on a dataset's training split, in
place; the weights and every other metadata key stay as they are.

For models exported before `body_range` carried `mean_shape` (such a model's keeper pulls towards
its prime's mean shape): run it on the dataset the model was trained on.

    python -m export.onnx.refit models/default.onnx data/synth
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from engine.contract import METADATA_KEY, POSE_DIM
from engine.errors import UsageError
from engine.plausibility import fit_body_range


def refit_body_range(model_path, data_dir) -> dict:
    """-> the new body_range, written into the model at model_path (UsageError for a file that is
    not a dancer model or a dataset without training recordings)."""
    import onnx

    from export.data.dataset import load_dataset
    from export.onnx.export import write_metadata

    path = Path(model_path)
    try:
        proto = onnx.load(str(path), load_external_data=False)
        meta = json.loads(next(p.value for p in proto.metadata_props if p.key == METADATA_KEY))
    except StopIteration:
        raise UsageError(f"{path}: no dancer metadata (not exported by dancer export)") from None
    except Exception as exc:  # DecodeError and friends for a file that is not a model
        raise UsageError(f"{path}: not a readable ONNX model ({type(exc).__name__})") from None
    train = load_dataset(data_dir, progress=False, features=meta["features"]).split("train")
    if not train:
        raise UsageError(f"{data_dir}: no recordings with split 'train' to fit the body range on")
    meta["body_range"] = fit_body_range(np.concatenate([r.motion.reshape(-1, POSE_DIM) for r in train]))
    write_metadata(path, meta)
    return meta["body_range"]


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="python -m export.onnx.refit", description=__doc__.splitlines()[0])
    parser.add_argument("model", help="the ONNX model to update in place")
    parser.add_argument("data", help="the dataset folder it was trained on")
    args = parser.parse_args(argv)
    try:
        body = refit_body_range(args.model, args.data)
    except UsageError as exc:
        print(f"refit_body: error: {exc}", file=sys.stderr)
        return 2
    print(f"wrote body_range ({', '.join(f'{n} {lo:.3f}..{hi:.3f}' for n, lo, hi in zip(body['names'], body['lo'], body['hi']))}) "
          f"and its mean shape into {args.model}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
