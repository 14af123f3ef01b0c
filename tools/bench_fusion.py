"""Benchmark of ICL's varmin fusion weights (prints figures; run by hand).

``fusion.varmin`` (every vehicle's row at once in closed form, NNLS only where a weight
meets its bound) against ``fusion.varmin_per_row`` (scipy's NNLS per vehicle, the
reference), one update's weights at rush-hour sizes: about 150 fusing vehicles with six
neighbours (penetration 0.1) and 1,600 with 22 (penetration 1.0). Prints the time per
update of each, their ratio (measured in one run, alternating), the largest weight
difference and the share of rows that needed NNLS.

Usage::

    python tools/bench_fusion.py [--repeat 5] [--satellites 9]
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from icl_sumo.estimation import fusion


def case(n: int, k: int, s: int, seed: int):
    """A graph of ``n`` vehicles each fusing ``k`` others (no self links, no repeats), the
    vehicles' maps ``G`` near the identity, common-error estimates spread by 1 m and the
    neighbourhood-mean target (the default ``icl.varmin_target``)."""
    rng = np.random.default_rng(seed)
    host = np.repeat(np.arange(n), k)
    nb = np.concatenate([rng.choice(np.delete(np.arange(n), i), k, replace=False) for i in range(n)])
    order = np.lexsort((nb, host))
    graph = fusion.FusionGraph(n, host[order], nb[order])
    g = np.tile(np.eye(2, s)[None], (n, 1, 1)) + 0.3 * rng.standard_normal((n, 2, s))
    est = rng.normal(0.0, 1.0, (n, s))
    return graph, g, est, fusion.neighbourhood_mean(graph, est)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--satellites", type=int, default=9)
    args = ap.parse_args(argv)
    print(f"{'load':34s} {'per row (NNLS)':>15s} {'batched':>9s} {'ratio':>6s} {'max |dw|':>9s} {'NNLS rows':>9s}")
    for label, n, k in (("0.1: 150 vehicles x 6 neighbours", 150, 6), ("1.0: 1,600 vehicles x 22 neighbours", 1600, 22)):
        graph, g, est, tgt = case(n, k, args.satellites, seed=1)
        t_ref, t_new = [], []
        for _ in range(args.repeat):  # alternating, so that the machine's drift hits both alike
            t0 = time.perf_counter()
            ref = fusion.varmin_per_row(graph, g, est, tgt)
            t1 = time.perf_counter()
            new = fusion.varmin(graph, g, est, tgt)
            t2 = time.perf_counter()
            t_ref.append(t1 - t0)
            t_new.append(t2 - t1)
        d = max(np.abs(ref.self_w - new.self_w).max(), np.abs(ref.link_w - new.link_w).max())
        starts, ends = graph.spans()
        size = ends - starts + 1
        md = fusion.max_degree(graph)
        # the share of rows whose closed form is infeasible (a bound active): solved by NNLS
        n_bad = 0
        for j, a in enumerate(starts):
            i = int(graph.host[a])
            m = np.r_[i, graph.neighbour[a:a + size[j] - 1]]
            y = (g[i] @ est[m].T)[None]
            prior = np.r_[md.self_w[i], md.link_w[a:a + size[j] - 1]][None]
            _, ok = fusion._simplex_lsq_batch(y, (g[i] @ tgt[i])[None], prior, np.ones_like(prior, bool), 0.01)
            n_bad += int(not ok[0])
        r, b = float(np.median(t_ref)), float(np.median(t_new))
        print(f"{label:34s} {r * 1e3:12.1f} ms {b * 1e3:6.1f} ms {r / b:5.1f}x {d:9.1e} {n_bad / starts.size:8.1%}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
