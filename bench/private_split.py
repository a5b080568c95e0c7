"""Experiment: private on k chunks per thread, taken dynamically (set_private_split).

    python bench/private_split.py --size large --steps 500 --repeats 20 --splits 1,4

Warms one settle bed, then times private at 1 thread and at 2 threads for each k
on copies of it, interleaved repeat by repeat; prints medians, minima and each
thread's force-phase busy time, and writes /tmp/private-split-<size>.json.
"""
import argparse
import json
import statistics
import time

import dempar
from dempar.build import kernels as K


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--size", default="large")
    p.add_argument("--steps", type=int, default=500)
    p.add_argument("--repeats", type=int, default=20)
    p.add_argument("--splits", default="1,4")
    a = p.parse_args()
    splits = [int(x) for x in a.splits.split(",")]
    bed = dempar.settle(size=a.size)
    bed.step(3000, "multicolour", 2)
    res: dict[str, list] = {}
    for _ in range(a.repeats):
        for t, k in [(1, 1)] + [(2, k) for k in splits]:
            K.set_private_split(k)
            s = bed.copy()
            s.step(20, "private", t)
            s.reset_timings()
            t0 = time.perf_counter()
            s.step(a.steps, "private", t)
            w = time.perf_counter() - t0
            res.setdefault(f"{t}:{k}", []).append(
                {"wall": w, "force": s.timings["force"], "busy": list(map(float, s.thread_timings["force"]))})
    ns = 1e9 / a.steps / bed.n
    m1 = statistics.median(r["wall"] for r in res["1:1"])
    for key, v in res.items():
        w = [r["wall"] for r in v]
        b = [statistics.median(r["busy"][i] for r in v) for i in range(len(v[0]["busy"]))]
        print(f"threads:split {key}: median {statistics.median(w) * ns:.2f} ns, min {min(w) * ns:.2f} ns, "
              f"efficiency from medians {m1 / statistics.median(w) / int(key[0]):.3f}, "
              f"force busy per thread (medians) {', '.join(f'{x:.3f}' for x in b)}")
    with open(f"/tmp/private-split-{a.size}.json", "w") as f:
        json.dump({"size": a.size, "steps": a.steps, "n": bed.n, "samples": res}, f)


if __name__ == "__main__":
    main()
