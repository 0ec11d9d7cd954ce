"""What a compiled CMA-ES update would buy: the ``torch_cholesky`` tell as shipped against torch.compile.

``python -m bench tell``. The update of one generation of 3 lockstep runs
(:meth:`BatchedCMA._tell_cholesky`: ranking, mean, paths, ``h_sigma``, the
active rank-one plus rank-mu covariance update, step size), at the sizes of
``bench e2e``'s networks, four ways on the same inputs:

* numpy, as shipped (one numpy call per operation, about 25 of them);
* the same operations in eager torch (:func:`tell_step`);
* :func:`tell_step` through ``torch.compile`` (inductor, shapes static, one
  graph per size), with its default Python wrapper and with
  ``cpp_wrapper=True`` (the graph's calls made from C++).

Each variant's result is checked against the shipped update (largest
difference relative to the state's scale). This is the measurement behind
the conclusion that a fused, compiled generation does not lift ``bench
e2e``'s share of the kernel: a compiled call's own overhead (guards,
wrapper, the matmul called outside the fused loops) costs about what the
numpy calls it replaces do.
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import math  # noqa: E402
import time  # noqa: E402
from collections.abc import Callable  # noqa: E402
from typing import Any  # noqa: E402

import numpy as np  # noqa: E402
import torch  # noqa: E402

from bench.bench_e2e import RUNS  # noqa: E402
from bench.common import load_average, markdown_table, timeit, write_result  # noqa: E402
from eant_torch.exploitation.batched_cma import BatchedCMA, CMAParameters  # noqa: E402

SIZES = (33, 48, 64)  # trainable weights of the smallest, a middle and the largest of bench e2e's networks
ROUNDS = 3  # every variant this many times per size, round robin; the fastest counts
WARM_GENERATIONS = 30  # the state is taken after this many generations on a sphere (paths and C not trivial)


def tell_step(x: torch.Tensor, values: torch.Tensor, z: torch.Tensor, mean: torch.Tensor, sigma: torch.Tensor,
              ps: torch.Tensor, pc: torch.Tensor, C: torch.Tensor, positive: torch.Tensor, weights: torch.Tensor,
              s: torch.Tensor) -> tuple[torch.Tensor, ...]:
    """:meth:`BatchedCMA._tell_cholesky` in torch: new ``mean, ps, pc, C, sigma``.

    ``weights``: the positive and the negative recombination weights ``[2, lambda]``; ``s``: the
    strategy's scalars as one tensor (a Python float would be a compile-time constant, and the one that
    changes every generation would recompile the graph), see :func:`scalars`.
    """
    mu = positive.shape[0]
    order = torch.argsort(values, dim=1, stable=True)
    index = order[:, :, None].expand(-1, -1, x.shape[2])
    ranked, whitened = torch.gather(x, 1, index), torch.gather(z, 1, index)
    new_mean = (positive[None, :, None] * ranked[:, :mu]).sum(1)
    step = (new_mean - mean) / sigma[:, None]
    y = (ranked - mean[:, None, :]) / sigma[:, None, None]
    ps = (1 - s[0]) * ps + s[1] * (positive[None, :, None] * whitened[:, :mu]).sum(1)
    ps_sq = (ps * ps).sum(1)
    hsig = ps_sq / s[2] / s[3] - 1 < s[4]
    pc = (1 - s[5]) * pc + (hsig * s[6])[:, None] * step
    w = weights[0] + weights[1] * (s[3] / ((whitened * whitened).sum(2).sqrt() + 1e-9) ** 2)
    decay = torch.where(hsig, s[7], s[8])
    left = torch.cat([y * w[:, :, None], s[9] * pc[:, None, :]], 1)
    right = torch.cat([y, pc[:, None, :]], 1)
    C = decay[:, None, None] * C + s[10] * torch.bmm(left.transpose(1, 2), right)
    sigma = sigma * torch.exp((s[11] * (ps_sq.sqrt() / s[12] - 1)).clamp(-1.0, 1.0))
    return new_mean, ps, pc, C, sigma


def scalars(p: CMAParameters, generation: int) -> torch.Tensor:
    """The scalars :func:`tell_step` reads, in its order."""
    hsig_norm = 1 - (1 - p.cs) ** (2 * generation)
    weight_sum = float(p.weights.sum())
    decay = [1 - p.c1 * (1 - stalled * p.cc * (2 - p.cc)) - p.cmu * weight_sum for stalled in (0, 1)]
    return torch.tensor([p.cs, math.sqrt(p.cs * (2 - p.cs) * p.mueff), hsig_norm, p.n, 1 + 4 / (p.n + 1), p.cc,
                         math.sqrt(p.cc * (2 - p.cc) * p.mueff), *decay, p.c1 / p.cmu, p.cmu, p.cs / p.damps,
                         p.chi_n], dtype=torch.float64)


def warm_state(n: int) -> tuple[BatchedCMA, np.ndarray, np.ndarray, np.ndarray]:
    """A ``torch_cholesky`` state after :data:`WARM_GENERATIONS` on a sphere, and one generation's
    candidates, values and normals (asked, not told)."""
    cma = BatchedCMA(x0=np.ones(n), sigma0=0.5, rngs=[np.random.default_rng(s) for s in range(RUNS)],
                     factor="cholesky")
    for _ in range(WARM_GENERATIONS):
        x = cma.ask()
        cma.tell(x, (x.numpy() ** 2).sum(-1))
    x = cma.ask()
    z = cma._z
    return cma, x.numpy().copy(), (x.numpy() ** 2).sum(-1), z.copy()


def measure(n: int) -> list[dict[str, Any]]:
    cma, x, values, z = warm_state(n)
    p = cma.params
    generation = cma.generation + 1
    state = {name: getattr(cma, name).copy() for name in ("mean", "sigma", "ps", "pc", "C")}

    def shipped() -> None:
        for name, value in state.items():
            setattr(cma, name, value)
        cma.generation = generation
        cma._tell_cholesky(x, values, z)

    shipped()
    expected = [getattr(cma, name).copy() for name in ("mean", "ps", "pc", "C", "sigma")]
    t = torch.from_numpy
    args = (t(x), t(values), t(z), t(state["mean"]), t(state["sigma"]), t(state["ps"]), t(state["pc"]),
            t(state["C"]), t(p.weights[: p.mu].copy()),
            t(np.stack([np.maximum(p.weights, 0.0), np.minimum(p.weights, 0.0)])), scalars(p, generation))
    rows = []
    variants: list[tuple[str, Callable[..., Any], float]] = [("numpy, as shipped", lambda *_: shipped(), 0.0),
                                                             ("torch, eager", tell_step, 0.0)]
    for label, options in (("torch.compile", {}), ("torch.compile, cpp_wrapper", {"cpp_wrapper": True})):
        compiled = torch.compile(tell_step, dynamic=False, fullgraph=True, options=options)
        start = time.perf_counter()
        compiled(*args)
        variants.append((label, compiled, time.perf_counter() - start))
    fastest = {label: float("inf") for label, _, _ in variants}
    for _ in range(ROUNDS):  # round robin, so that a slow moment of the machine does not fall on one variant
        for label, fn, _ in variants:
            fastest[label] = min(fastest[label], timeit(lambda: fn(*args), min_time=0.2, repeats=3))
    baseline = fastest[variants[0][0]]
    for label, fn, compile_s in variants:
        seconds = fastest[label]
        if label.startswith("numpy"):
            difference = 0.0
        else:
            got = [a.numpy() for a in fn(*args)]
            difference = max(float(np.abs(g - e).max() / max(np.abs(e).max(), 1e-300)) for g, e in zip(got, expected))
        rows.append({"n": n, "popsize": p.popsize, "variant": label, "us_per_tell": 1e6 * seconds,
                     "vs_shipped": seconds / baseline, "compile_s": compile_s, "max_relative_difference": difference})
        print(f"  n={n} {label}: {1e6 * seconds:.1f} us per tell ({seconds / baseline:.2f}x the shipped update)",
              flush=True)
    return rows


def main() -> None:
    torch.set_num_threads(1)
    rows = [row for n in SIZES for row in measure(n)]
    table = markdown_table(
        ["trainable weights", "popsize", "variant", "us per tell", "vs shipped", "compile s", "largest difference"],
        [[r["n"], r["popsize"], r["variant"], round(r["us_per_tell"], 1), f"{r['vs_shipped']:.2f}x",
          round(r["compile_s"], 1) if r["compile_s"] else "", f"{r['max_relative_difference']:.1e}"] for r in rows])
    notes = (f"One generation's update of {RUNS} lockstep runs (float64), the state taken after {WARM_GENERATIONS} "
             f"generations on a sphere; {ROUNDS} rounds over the variants, round robin, each the best of 3 blocks "
             "of 0.2 s, the fastest counting; compiled with static shapes (one graph per size); 'compile s' is the "
             "first call (several seconds on a cold inductor cache, a cache load on a warm one), not in 'us per tell'; "
             "'largest difference': against the shipped update, relative to each array's largest value. "
             f"Load average at the end: {load_average()}.")
    write_result("tell", title="What a compiled CMA-ES update would buy (torch_cholesky tell, 3 runs)",
                 command="python -m bench tell", rows=rows, markdown=table, notes=notes)


if __name__ == "__main__":
    main()
