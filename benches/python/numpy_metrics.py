"""The metrics kernel's work done with numpy (vectorised per scene, the usual way): joint minADE/minFDE and
the ADE-argmin index of every scene. Prints one JSON object with the best time of --repeat passes and the
means, for the Rust kernel to be compared with on the same batch.

usage: numpy_metrics.py PRED.f32 GT.f32 AGENTS.u32 REPEAT
"""

import json
import sys
import time

import numpy as np


def main():
    pred_file, gt_file, agents_file, repeat = sys.argv[1], sys.argv[2], sys.argv[3], int(sys.argv[4])
    pred = np.fromfile(pred_file, dtype=np.float32)
    gt = np.fromfile(gt_file, dtype=np.float32)
    agents = np.fromfile(agents_file, dtype=np.uint32)
    scenes, p, g = [], 0, 0
    for n in agents:
        scenes.append((pred[p : p + 20 * n * 24].reshape(20, n, 12, 2), gt[g : g + n * 24].reshape(n, 12, 2)))
        p += 20 * n * 24
        g += n * 24
    best = float("inf")
    for _ in range(repeat):
        started = time.perf_counter()
        ade, fde, idx = [], [], []
        for P, G in scenes:
            d = np.linalg.norm(P.astype(np.float64) - G[None], axis=-1)
            ade_k = d.mean(axis=(1, 2))
            fde_k = d[:, :, -1].mean(axis=1)
            ade.append(ade_k.min())
            fde.append(fde_k.min())
            idx.append(int(np.argmin(ade_k)))
        best = min(best, time.perf_counter() - started)
    print(json.dumps({"seconds": best, "min_ade": float(np.mean(ade)), "min_fde": float(np.mean(fde))}))


if __name__ == "__main__":
    main()
