"""The CPU kernel costs that shaped the env and the policy forward (docs/performance.md).

    python benchmarks/cpu_kernels.py              # 2 threads
    python benchmarks/cpu_kernels.py --threads 1

Prints, in microseconds (best of ``--repeats`` calls):

* elementwise kernels over one (1024, 12, 18) float32 pair tensor, the shape of ``MiningEnv``'s agent-to-entity
  offsets at 1024 CIM teams: a multiply, ``torch.where`` and ``masked_fill`` with a bool mask, comparisons
  written into bool and into float32, the bool -> float conversion;
* streaming bandwidth: one sum over 8, 24 and 48 MB (48 MB: the weights of 1,200 distinct 24 -> 64 x 3 -> 3
  policies; what fits the 32 MiB L3 streams several times faster);
* the batched per-slot policy forward (``torch.baddbmm`` over 1,200 slots, 4 layers), float32 and bfloat16.
"""

from __future__ import annotations

import argparse

import torch
from _timing import timeit  # benchmarks/_timing.py (scripts run from benchmarks/)


def best_us(fn, repeats: int) -> float:
    """Best of ``repeats`` calls, in microseconds."""
    return 1e3 * timeit(fn, repeats)[0]


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--repeats", type=int, default=200)
    args = parser.parse_args(argv)
    torch.set_num_threads(args.threads)
    g = torch.Generator().manual_seed(0)
    B, S, N = 1024, 12, 18
    a = torch.rand(B, S, N, generator=g)
    b = torch.rand(B, S, N, generator=g)
    mask = a < 0.5
    maskf = mask.float()
    out_f = torch.empty(B, S, N)
    out_b = torch.empty(B, S, N, dtype=torch.bool)
    print(f"# torch {torch.__version__}, {args.threads} threads, {torch.backends.cpu.get_cpu_capability()}")
    print(f"## elementwise over ({B}, {S}, {N}) float32, us")
    ops = {
        "a * b": lambda: a * b,
        "a * float mask": lambda: a * maskf,
        "a * bool mask": lambda: a * mask,
        "torch.where(bool mask, a, 0.0)": lambda: torch.where(mask, a, 0.0),
        "a.masked_fill(bool mask, 0.0)": lambda: a.masked_fill(mask, 0.0),
        "torch.lt(a, b) -> bool": lambda: torch.lt(a, b, out=out_b),
        "torch.lt(a, b) -> float32": lambda: torch.lt(a, b, out=out_f),
        "bool mask .float()": lambda: mask.float(),
        "bool mask .long()": lambda: mask.long(),
        "a.sqrt()": lambda: a.sqrt(),
        "a.amin(-1)": lambda: a.amin(-1),
    }
    for name, fn in ops.items():
        print(f"{name:>32} | {best_us(fn, args.repeats):9.1f}")

    print("## streaming and the per-slot policy forward (1,200 slots, 24 -> 64 -> 64 -> 64 -> 3), us")
    for mb in (8, 24, 48):
        big = torch.rand(mb * 250_000, generator=g)
        print(f"{f'sum over {mb} MB':>32} | {best_us(big.sum, 50):9.1f}")
    M = 1200
    dims = [(24, 64), (64, 64), (64, 64), (64, 3)]
    for dtype in (torch.float32, torch.bfloat16):
        weights = [torch.randn(M, o, i, generator=g).to(dtype).transpose(1, 2) for i, o in dims]
        biases = [torch.randn(M, 1, o, generator=g).to(dtype) for _, o in dims]
        x0 = torch.randn(M, 1, 24, generator=g).to(dtype)

        def forward(weights=weights, biases=biases, x0=x0):
            x = x0
            for w, bias in zip(weights, biases, strict=True):
                x = torch.baddbmm(bias, x, w).relu_()
            return x

        mb = sum(w.numel() for w in weights) * weights[0].element_size() / 1e6
        print(f"{f'baddbmm forward {str(dtype)[6:]} ({mb:.0f} MB)':>32} | {best_us(forward, 50):9.1f}")


if __name__ == "__main__":
    from _report import run  # benchmarks/_report.py: --json PATH

    run(main)
