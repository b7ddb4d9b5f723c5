"""The floor: a heuristic called in a plain in-process Python loop on pre-built arrays, with numpy's RNG
reset before every scene exactly as the evaluator does. No isolation, no output checks, no scoring: what
the candidate's own code costs. Prints one JSON object with the best time of --repeat loops.

usage: floor.py OBS.f32 AGENTS.u32 HEURISTIC.py REPEAT
"""

import importlib.util
import json
import sys
import time

import numpy as np


def main():
    obs_file, agents_file, heuristic, repeat = sys.argv[1], sys.argv[2], sys.argv[3], int(sys.argv[4])
    obs = np.fromfile(obs_file, dtype=np.float32)
    agents = np.fromfile(agents_file, dtype=np.uint32)
    scenes, at = [], 0
    for n in agents:
        scenes.append(obs[at : at + n * 16].reshape(n, 8, 2).copy())
        at += n * 16
    spec = importlib.util.spec_from_file_location("candidate", heuristic)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    fn = module.predict_trajectory
    best = float("inf")
    for _ in range(repeat):
        started = time.perf_counter()
        for x in scenes:
            np.random.seed(3)
            fn(x)
        best = min(best, time.perf_counter() - started)
    print(json.dumps({"seconds": best, "scenes": len(scenes)}))


if __name__ == "__main__":
    main()
