"""Single-op timings behind the training-speed analysis of docs/BENCHMARKS.md (one torch thread, median µs).

- memory bandwidth of one core: copies of 0.5 and 2 MiB (inside / beyond a 2 MiB L2);
- a multiply and a ReLU of 320 and 640 KiB with their operands in cache and with the cache evicted first;
- the HGCN mixer's no-grad forward: its three pieces (hypergraph convolutions, QMIX weights, mixing) timed one by
  one against the whole;
- a 2560 x 64 x 64 layer: addmm + ReLU, oneDNN's fused linear + ReLU, and a bfloat16 product.

Usage::

    python benchmarks/bench_ops.py
"""

from __future__ import annotations

import statistics
import time
from collections.abc import Callable

import torch as th

from sb3_hcmix.mixers import make_mixer
from sb3_hcmix.utils import set_torch_threads

_EVICT = th.empty(0)


def median_us(fn: Callable[[], object], evict: bool = False, repeats: int = 300) -> float:
    """Median wall time of ``fn`` in µs; ``evict`` rewrites 8 MiB of other memory before each call."""
    times = []
    for i in range(repeats + 20):
        if evict:
            _EVICT.mul_(1.0)
        start = time.perf_counter()
        fn()
        if i >= 20:
            times.append(time.perf_counter() - start)
    return 1e6 * statistics.median(times)


def main() -> None:
    global _EVICT
    set_torch_threads(1)
    _EVICT = th.randn(2 * 2**20)  # 8 MiB
    rows: list[tuple[str, float]] = []
    for mib in (0.5, 2.0):
        src = th.randn(int(mib * 2**20 / 4))
        dst = th.empty_like(src)
        us = median_us(lambda d=dst, s=src: d.copy_(s))
        rows.append((f"copy {mib} MiB ({2 * mib / 1024 / (us * 1e-6):.0f} GB/s)", us))
    for width in (32, 64):  # (2560, 32) = 320 KiB, (2560, 64) = 640 KiB
        x = th.rand(2560, width)
        for evict in (False, True):
            where = "cache evicted" if evict else "in cache"
            rows.append((f"multiply {width * 10} KiB, {where}", median_us(lambda t=x: t * t, evict)))
            rows.append((f"ReLU {width * 10} KiB, {where}", median_us(lambda t=x: t.relu(), evict)))

    mixer = make_mixer("hgcn", 10, 40, 20)
    qs, state, obs = th.randn(256, 10), th.randn(256, 40), th.rand(256, 10, 20)
    with th.no_grad():
        weights = mixer.qmix.hyper_weights(state)
        refined = mixer.refine(qs, obs)
        pieces = (
            median_us(lambda: mixer.refine(qs, obs))  # hypergraph + both convolutions
            + median_us(lambda: mixer.qmix.hyper_weights(state))
            + median_us(lambda: mixer.qmix.mix_with_weights(refined, weights))
        )
        rows.append(("HGCN mixer no-grad forward, pieces one by one (sum)", pieces))
        rows.append(("HGCN mixer no-grad forward, whole", median_us(lambda: mixer(qs, state, obs))))

    x, w, b = th.randn(2560, 64), th.randn(64, 64), th.randn(64)
    rows.append(("2560x64x64 addmm + ReLU, cache evicted", median_us(lambda: th.addmm(b, x, w.t()).relu_(), True)))
    try:
        fused = median_us(lambda: th.ops.mkldnn._linear_pointwise(x, w, b, "relu", [], ""), True)
        rows.append(("2560x64x64 oneDNN fused linear + ReLU, cache evicted", fused))
    except (RuntimeError, AttributeError) as exc:  # builds without oneDNN
        print(f"oneDNN fused linear unavailable: {exc}")
    rows.append(("2560x64x64 float32 mm", median_us(lambda: x @ w)))
    xb, wb = x.bfloat16(), w.bfloat16()
    rows.append(("2560x64x64 bfloat16 mm", median_us(lambda: xb @ wb)))

    print(f"\ntorch {th.__version__}, {th.get_num_threads()} thread\n")
    print("| op | µs (median) |\n|---|---:|")
    for name, us in rows:
        print(f"| {name} | {us:.1f} |")


if __name__ == "__main__":
    main()
