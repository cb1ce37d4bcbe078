"""RK4 step throughput: one batched call over 500 states vs a per-state Python loop.

Both paths evaluate the same compiled derivation (rwip.plant.model); the ratio shows
what batching buys. Usage: ``python benchmarks/plant.py`` (updates reports/benchmarks.md).
"""

from __future__ import annotations

import time

import numpy as np

from rwip.benchmarking import machine_line, update_section
from rwip.plant import Plant, PlantParams


def best_of(fn, repeats: int) -> float:
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return min(times)


def main(batch: int = 500, steps: int = 200) -> str:
    rng = np.random.default_rng(0)
    base = PlantParams()
    plant = Plant(base)
    x = np.column_stack([rng.uniform(-0.7, 0.7, (batch, 2)), rng.uniform(-5, 5, (batch, 2)), rng.uniform(-300, 300, (batch, 2))])
    u = rng.uniform(-3, 3, (batch, 2))
    params = np.stack([base.perturbed(m, 0.9, 1.0, 0.31).to_vector() for m in rng.uniform(0, 0.3, batch)])
    plant.step(x, u, 0.01, params=params)  # build and load the compiled map once

    def batched():
        xs = x
        for _ in range(steps):
            xs = plant.step(xs, u, 0.01, params=params)

    def looped():
        for i in range(batch):
            xi = x[i]
            for _ in range(steps // 20):
                xi = plant.step(xi, u[i], 0.01, params=params[i])

    t_batch = best_of(batched, 5) / (batch * steps) * 1e6
    t_loop = best_of(looped, 3) / (batch * (steps // 20)) * 1e6
    md = "\n".join([
        "## Plant: RK4 step throughput (`python benchmarks/plant.py`)",
        "",
        machine_line(),
        "",
        f"Batch of {batch} states, each with its own plant parameters, one core.",
        "",
        "| path | µs per state-step |",
        "|---|---|",
        f"| batched (`Plant.step` on (B, 6)) | {t_batch:.3f} |",
        f"| per-state Python loop, same compiled function | {t_loop:.3f} |",
        f"| **speed-up** | **{t_loop / t_batch:.0f}×** |",
        "",
        "Goal: ≤ 2 µs per state-step batched.",
    ])
    update_section("plant", md)
    return md


if __name__ == "__main__":
    print(main())
