#!/usr/bin/env python3
"""Peer benchmark: pyFM's functional-map pipeline on the lion → cat pair that `align` and
`bench-align --mesh` time: both spectra at k = 100, WKS descriptors, the least-squares fit with
the descriptor-commutativity and orientation terms, ZoomOut 20 → 100 (`--subsample N`: on a
farthest-point sample of N vertices of each shape) and the point map of the refined map.
Prints each stage's seconds (medians of --repeat runs) and, as JSON on the last line, the total.

    pip install pyfmaps numpy scipy
    python3 tools/peer_align.py [--data ../shared/data] [--repeat 3]
"""
import argparse
import json
import os
import time

from pyFM.functional import FunctionalMapping
from pyFM.mesh import TriMesh


def run(lion, cat, subsample=None):
    times = {}
    t = time.perf_counter()
    m1, m2 = TriMesh(lion), TriMesh(cat)
    fm = FunctionalMapping(m1, m2)
    fm.preprocess(n_descr=100, descr_type="WKS", k_process=100, subsample_step=5)
    times["spectra + WKS"] = time.perf_counter() - t
    t = time.perf_counter()
    fm.fit(K=(20, 20), w_descr=1e0, w_lap=1e-2, w_dcomm=1e-1, w_orient=1e-1)
    times["fit"] = time.perf_counter() - t
    t = time.perf_counter()
    fm_zo = fm.zoomout_refine(nit=16, step=5, subsample=subsample)  # 20 → 100 by 5
    times["ZoomOut 20 → 100"] = time.perf_counter() - t
    t = time.perf_counter()
    p2p = fm.get_p2p(FM=fm_zo)
    times["point map"] = time.perf_counter() - t
    times["total"] = sum(times.values())
    return times, p2p


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--data", default=os.environ.get("SPECTRALFLOW_DATA", "../shared/data"))
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument(
        "--subsample",
        type=int,
        default=None,
        help="ZoomOut on a farthest-point sample of this many vertices of each shape",
    )
    a = ap.parse_args()
    d = os.path.join(a.data, "pyfm-cat-lion")
    lion, cat = os.path.join(d, "lion-00.off"), os.path.join(d, "cat-00.off")
    runs = [run(lion, cat, a.subsample)[0] for _ in range(a.repeat)]
    med = {k: sorted(r[k] for r in runs)[len(runs) // 2] for k in runs[0]}
    sub = f", ZoomOut on {a.subsample} samples" if a.subsample else ""
    print(f"pyFM lion -> cat, median of {a.repeat}{sub}")
    for k, v in med.items():
        print(f"  {k}: {v:.3f} s")
    print(json.dumps({"seconds": med}))


if __name__ == "__main__":
    main()
