"""The published design, re-created to measure its cost: one fresh interpreter per candidate, which
re-reads and re-parses the text files into scenes (the Social-GAN window rule, in numpy), calls the
heuristic scene by scene with the per-scene reseeding, and scores with numpy. Written here from the
description of the reference implementation; prints one JSON object with the scores.

usage: published.py HEURISTIC.py DATA_DIR SPLIT PART [PROCESSES]

With PROCESSES > 1 the scenes are scored by a process pool of that size (contiguous chunks, one
import of the heuristic per process), as the reference evaluation script runs its candidates.
"""

import glob
import importlib.util
import json
import multiprocessing
import os
import sys

import numpy as np


def scenes_of(path):
    data = np.loadtxt(path, delimiter="\t", ndmin=2)
    frames = np.unique(data[:, 0])
    by_frame = [data[data[:, 0] == f] for f in frames]
    out = []
    for start in range(0, len(frames) - 19):
        window = np.concatenate(by_frame[start : start + 20])
        tracks = []
        for ped in np.unique(window[:, 1]):
            rows = window[window[:, 1] == ped]
            if len(rows) == 20:
                tracks.append(np.around(rows[:, 2:], 4))
        if len(tracks) >= 2:
            out.append(np.stack(tracks).astype(np.float32))
    return out


_module = None


def _load(heuristic):
    global _module
    spec = importlib.util.spec_from_file_location("candidate", heuristic)
    _module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(_module)


def _score(scenes):
    ade, fde = [], []
    for scene in scenes:
        np.random.seed(3)
        pred = np.asarray(_module.predict_trajectory(scene[:, :8]), dtype=np.float64)
        d = np.linalg.norm(pred - scene[None, :, 8:], axis=-1)
        ade.append(d.mean(axis=(1, 2)).min())
        fde.append(d[:, :, -1].mean(axis=1).min())
    return ade, fde


def main():
    heuristic, data_dir, split, part = sys.argv[1:5]
    processes = int(sys.argv[5]) if len(sys.argv) > 5 else 1
    folder = os.path.join(data_dir, "eth_ucy", split, part) if split != "sdd" else os.path.join(data_dir, "sdd", "test")
    scenes = [s for f in sorted(glob.glob(os.path.join(folder, "*.txt"))) for s in scenes_of(f)]
    if processes > 1:
        step = -(-len(scenes) // processes)
        chunks = [scenes[i : i + step] for i in range(0, len(scenes), step)]
        with multiprocessing.get_context("fork").Pool(processes, initializer=_load, initargs=(heuristic,)) as pool:
            parts = pool.map(_score, chunks)
        ade = [a for p in parts for a in p[0]]
        fde = [f for p in parts for f in p[1]]
    else:
        _load(heuristic)
        ade, fde = _score(scenes)
    print(json.dumps({"scenes": len(scenes), "min_ade": float(np.mean(ade)), "min_fde": float(np.mean(fde))}))


if __name__ == "__main__":
    main()
