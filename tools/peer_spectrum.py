#!/usr/bin/env python3
"""Peer benchmark: libigl `cotmatrix` + `massmatrix` + scipy `eigsh(k, M, sigma=-0.01)`.

Times the same operator build + k lowest generalized eigenpairs that `bench-spectrum` times,
on the meshes it wrote to target/bench-meshes/ (run it first), normalized the same way
(bounding-box centre at the origin, farthest vertex at distance 1).

    pip install libigl scipy numpy
    python3 tools/peer_spectrum.py [--k 32] [--repeat 3] [--max-vertices 600000]
"""
import argparse
import glob
import os
import resource
import time

import igl
import numpy as np
import scipy.sparse.linalg as sla


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--k", type=int, default=32)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--max-vertices", type=int, default=600000)
    ap.add_argument("--dir", default="target/bench-meshes")
    a = ap.parse_args()
    rows = []
    for path in sorted(glob.glob(os.path.join(a.dir, "*.obj")), key=os.path.getsize):
        v, f = igl.read_triangle_mesh(path)
        if len(v) > a.max_vertices:
            continue
        c = (v.min(0) + v.max(0)) / 2
        v = (v - c) / np.linalg.norm(v - c, axis=1).max()
        times = []
        for _ in range(a.repeat if len(v) < 300000 else 1):
            t0 = time.perf_counter()
            L = -igl.cotmatrix(v, f)
            M = igl.massmatrix(v, f, igl.MASSMATRIX_TYPE_BARYCENTRIC)
            t1 = time.perf_counter()
            vals, vecs = sla.eigsh(L, k=a.k, M=M, sigma=-0.01)
            t2 = time.perf_counter()
            times.append((t1 - t0, t2 - t1, t2 - t0))
        times.sort(key=lambda t: t[2])
        lap, eig, tot = times[len(times) // 2]
        r = L @ vecs - (M @ vecs) * vals
        res = (np.linalg.norm(r, axis=0) / np.linalg.norm(M @ vecs, axis=0)).max()
        rows.append((os.path.basename(path)[:-4], len(v), lap, eig, tot, len(v) / tot, res))
        print(f"{rows[-1][0]:<12} {len(v):>9} laplacian {lap:8.3f} eigsh {eig:8.3f} total {tot:8.3f} s  {len(v)/tot:10.0f} vertices/s  max residual {res:.1e}", flush=True)
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print(f"peak memory (whole run): {peak:.0f} MiB")


if __name__ == "__main__":
    main()
