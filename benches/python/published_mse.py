"""The `mse` protocol of the published TrajEvo code (its evaluation script since July 2025), written
again in numpy from its definition, to check `trajevo-rs eval --metric mse` against. Per scene: numpy
reseeded with 3, the heuristic's 20 samples P [20, N, 12, 2] against the truth G [N, 12, 2]; MSE_k is
the mean of (P - G)^2 over agents, steps and both coordinates; k* is the first index of the lowest
MSE_k; ADE_k* and FDE_k* (mean Euclidean error over agents and steps, over agents at the last step)
and MSE_k* are that scene's figures; a split's figures are the plain means over scenes, and the
histogram counts k*. The scenes are cut by `published.py`'s Social-GAN window rule.

Computed twice: in float64 from the float32 arrays (as the Rust kernel does) and in float32
throughout (as a float32 tensor computation would); prints one JSON object.

usage: published_mse.py HEURISTIC.py DATA_DIR SPLIT PART
"""

import glob
import importlib.util
import json
import os
import sys

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from published import scenes_of  # noqa: E402


def scene_figures(pred, truth, dtype):
    """(ADE, FDE, MSE, k*) of one scene under the mse protocol, computed in `dtype`."""
    diff = pred.astype(dtype) - truth.astype(dtype)[None]
    dist = np.sqrt(np.sum(diff * diff, axis=-1))  # [K, N, 12]
    ade = dist.mean(axis=(1, 2))
    fde = dist[:, :, -1].mean(axis=1)
    mse = (diff * diff).mean(axis=(1, 2, 3))
    best = int(np.argmin(mse))  # first index of the minimum
    return float(ade[best]), float(fde[best]), float(mse[best]), best


def main():
    heuristic, data_dir, split, part = sys.argv[1:5]
    folder = os.path.join(data_dir, "eth_ucy", split, part) if split != "sdd" else os.path.join(data_dir, "sdd", "test")
    scenes = [s for f in sorted(glob.glob(os.path.join(folder, "*.txt"))) for s in scenes_of(f)]
    spec = importlib.util.spec_from_file_location("candidate", heuristic)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    rows = {"float64": [], "float32": []}
    for scene in scenes:
        np.random.seed(3)
        pred = np.asarray(module.predict_trajectory(scene[:, :8].copy()), dtype=np.float32)
        assert pred.shape == (20, scene.shape[0], 12, 2), pred.shape
        for name, dtype in (("float64", np.float64), ("float32", np.float32)):
            rows[name].append(scene_figures(pred, scene[:, 8:], dtype))
    out = {"scenes": len(scenes)}
    for name, figures in rows.items():
        ade, fde, mse, best = zip(*figures)
        out[name] = {
            "min_ade": float(np.mean(ade)),
            "min_fde": float(np.mean(fde)),
            "mse": float(np.mean(mse)),
            "best_index_counts": np.bincount(best, minlength=20).tolist(),
        }
    print(json.dumps(out))


if __name__ == "__main__":
    main()
