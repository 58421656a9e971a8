"""Time of :meth:`NoveltyArchive.novelty` (equation 1, vectorized ``torch.cdist`` + ``topk``).

Archive sizes {1e3, 1e4, 5e4} x queries {10, 1000}, latent dimension 2, K = 10, 2 CPU threads by default. For
the smallest archive it also times a pure-Python reference (a loop over queries and entries with
``math.dist``, then a sort), after checking that both give the same scores. Prints a table; asserts nothing.

Run: ``python benchmarks/archive_knn.py [--sizes 1000 10000 50000 --queries 10 1000 --k 10 --threads 2]``.
"""

from __future__ import annotations

import argparse
import math

import torch
from _timing import timeit  # benchmarks/_timing.py (scripts run from benchmarks/)
from tensordict import TensorDict

from daim_torchrl.archives import NoveltyArchive


def python_novelty(queries: list[list[float]], points: list[list[float]], k: int) -> list[float]:
    """Equation 1 by brute force in pure Python (the oracle of the tests)."""
    out = []
    for q in queries:
        nearest = sorted(math.dist(q, p) for p in points)[:k]
        out.append(sum(nearest) / len(nearest))
    return out


def filled_archive(size: int, latent_dim: int, gen: torch.Generator) -> NoveltyArchive:
    archive = NoveltyArchive(num_params=1, latent_dim=latent_dim, capacity=size)
    archive.add(torch.zeros(size, 1), torch.zeros(size), torch.randn(size, latent_dim, generator=gen), episodes=TensorDict({"x": torch.zeros(size, 1)}, batch_size=[size]), uids=torch.arange(size))
    return archive


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", type=int, nargs="+", default=[1_000, 10_000, 50_000])
    parser.add_argument("--queries", type=int, nargs="+", default=[10, 1_000])
    parser.add_argument("--latent-dim", type=int, default=2)
    parser.add_argument("--k", type=int, default=10)
    parser.add_argument("--repeats", type=int, default=10)
    parser.add_argument("--threads", type=int, default=2)
    args = parser.parse_args()

    torch.set_num_threads(args.threads)
    gen = torch.Generator().manual_seed(0)
    rows = []
    smallest = min(args.sizes)
    for size in args.sizes:
        archive = filled_archive(size, args.latent_dim, gen)
        for m in args.queries:
            queries = torch.randn(m, args.latent_dim, generator=gen)
            lo, med = timeit(lambda a=archive, q=queries: a.novelty(q, args.k), args.repeats)
            ref = ""
            if size == smallest:
                q_list, p_list = queries.tolist(), archive.descriptors.tolist()
                want = torch.tensor(python_novelty(q_list, p_list, args.k))
                torch.testing.assert_close(archive.novelty(queries, args.k), want, rtol=1e-5, atol=1e-5)
                ref_min, _ = timeit(lambda q=q_list, p=p_list: python_novelty(q, p, args.k), 1)
                ref = f"{ref_min:.1f} | {ref_min / lo:.0f}x"
            rows.append((size, m, lo, med, 1e3 * med / m, ref or " | "))

    print(
        f"# NoveltyArchive.novelty, latent_dim {args.latent_dim}, K = {args.k}, {args.threads} threads, "
        f"torch {torch.__version__}, min/median of {args.repeats} calls"
    )
    print(
        "| archive size | queries | min ms | median ms | us per query (median) | pure Python ms | speed-up |"
    )
    print("|---|---|---|---|---|---|---|")
    for size, m, lo, med, per_query, ref in rows:
        print(f"| {size:,} | {m:,} | {lo:.2f} | {med:.2f} | {per_query:.1f} | {ref} |")


if __name__ == "__main__":
    from _report import run  # benchmarks/_report.py: --json PATH

    run(main)
