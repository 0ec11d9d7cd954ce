"""Fitness-evaluation throughput of compiled networks, against neat-python's per-sample evaluation.

One "fitness evaluation" is one candidate network run over all B samples, so a
batched pass over P candidates does P evaluations. The networks are grown the
way EANT grows them: the paper's minimal start (10 inputs, 3 outputs, every
output neuron fed by every input), then new tanh hidden neurons each fed by a
random subset of the inputs and inserted as an input of a random existing
neuron, plus a few forward jumpers.

neat-python's ``FeedForwardNetwork`` is given the same topology and weights
(checked to give the same outputs) and timed per sample on a subset of the
samples; its time per evaluation is that per-sample time times B.

A second table compares the dense per-level kernel of ``eant_torch.genome.compiler``
with the per-edge gather kernel it replaced (``index_select`` of each edge's
source row, scaled, ``index_add_`` into its neuron), and a third the tanh of
the hidden neurons as the kernel computes it (``2 sigmoid(2 a) - 1``) with
``torch.tanh_``, on the ``[P, hidden, B]`` activations of a pass.
"""

from __future__ import annotations

import math
import os
from collections.abc import Callable

import numpy as np
import torch

from bench.common import markdown_table, timeit, write_result
from eant_torch.genome.linear import INPUT, JUMPER_FORWARD, NEURON, Genome, GenomeError, minimal
from eant_torch.genome.compiler import compile_genome

POPULATIONS = (1, 15, 45)
BATCHES = (1023, 58677)
NEAT_SAMPLES = 300


def grown_genome(rng: np.random.Generator, n_weights: int, *, n_inputs: int = 10, n_outputs: int = 3,
                 jumper_every: int = 25) -> Genome:
    """An EANT-style grown genome of about ``n_weights`` genes (no recurrent jumpers)."""
    genes = minimal(n_inputs, n_outputs).to_dict()["genes"]
    next_id, jumpers = n_outputs, 0

    def valid(candidate: list[dict]) -> bool:
        try:
            Genome.from_genes(candidate, n_inputs=n_inputs, n_outputs=n_outputs)
        except GenomeError:
            return False
        return True

    n_jumpers = max(2, n_weights // jumper_every)
    while len(genes) < n_weights - n_jumpers + jumpers or jumpers < n_jumpers:
        neurons = [i for i, g in enumerate(genes) if g["kind"] == "neuron"]
        grown = len(genes) >= n_weights - n_jumpers + jumpers  # only jumpers are missing
        if jumpers < n_jumpers and len(neurons) > n_outputs + 1 and (grown or rng.random() < 0.3):
            at, source = rng.choice(neurons, 2, replace=False)
            new = [{"kind": "jumper_forward", "source": genes[source]["id"], "weight": 0.0}]
        else:
            at, k = int(rng.choice(neurons)), int(rng.integers(2, 6))
            new = [{"kind": "neuron", "id": next_id, "inputs": k, "weight": 0.0, "activation": "tanh"}]
            new += [{"kind": "input", "input": int(i), "weight": 0.0} for i in rng.choice(n_inputs, k, replace=False)]
        candidate = genes[: at + 1] + new + genes[at + 1 :]
        candidate[at] = dict(candidate[at], inputs=candidate[at]["inputs"] + 1)
        if valid(candidate):
            genes = candidate
            if new[0]["kind"] == "neuron":
                next_id += 1
            else:
                jumpers += 1
    genome = Genome.from_genes(genes, n_inputs=n_inputs, n_outputs=n_outputs)
    return genome.with_weights(rng.normal(0.0, 0.5, len(genome)))


def neat_network(genome: Genome):
    """The same feed-forward network as a ``neat.nn.FeedForwardNetwork`` (inputs -1..-n, outputs 0..m-1)."""
    import neat

    if genome.has_recurrence:
        raise ValueError("genome must be feed-forward for neat's FeedForwardNetwork")
    activations = {0: lambda s: s, 1: math.tanh, 2: lambda s: 1.0 / (1.0 + math.exp(-s))}
    parent, gene_of = genome.parents(), genome.neuron_index()
    key = {int(g): 1000 + int(genome.ref[g]) for g in np.flatnonzero(genome.kind == NEURON)}
    links: dict[int, list[tuple[int, float]]] = {g: [] for g in key}
    for i, p in enumerate(parent):
        if p < 0:
            continue
        kind = genome.kind[i]
        source = -1 - int(genome.ref[i]) if kind == INPUT else key[i if kind == NEURON else gene_of[int(genome.ref[i])]]
        links[int(p)].append((source, float(genome.weights[i])))
    order: list[int] = []  # topological: a neuron after everything it reads
    done: set[int] = set()

    def visit(g: int) -> None:
        for i, p in enumerate(parent):
            if p == g and genome.kind[i] in (NEURON, JUMPER_FORWARD):
                dep = i if genome.kind[i] == NEURON else gene_of[int(genome.ref[i])]
                if dep not in done:
                    visit(dep)
        done.add(g)
        order.append(g)

    for g in key:
        if g not in done:
            visit(g)
    node_evals = [(key[g], activations[int(genome.activation[g])], sum, 0.0, 1.0, links[g]) for g in order]
    outputs = genome.output_genes()
    node_evals += [(j, activations[0], sum, 0.0, 1.0, [(key[int(g)], float(genome.weights[g]))])
                   for j, g in enumerate(outputs)]
    inputs = [-1 - i for i in range(genome.n_inputs)]
    return neat.nn.FeedForwardNetwork(inputs, list(range(len(outputs))), node_evals)


def gather_forward(genome: Genome) -> Callable[[torch.Tensor, torch.Tensor], torch.Tensor]:
    """The per-edge gather kernel, for comparison: ``f(x [B, n_in], W [P, L]) -> [P, B, n_out]``.

    Values live in ``[P, n_inputs + n_neurons, B]`` (columns sorted by level, then
    activation); per level, each incoming edge's source row is gathered, scaled by
    its weight and ``index_add_``-ed into its neuron's row, then activated.
    """
    parent, gene_of = genome.parents(), genome.neuron_index()
    level: dict[int, int] = {}
    for g in np.flatnonzero(genome.kind == NEURON)[::-1]:  # children lie to the right of their parent
        _level(genome, int(g), parent, gene_of, level)
    order = sorted(level, key=lambda g: (level[g], int(genome.activation[g]), g))
    n_in = genome.n_inputs
    column = {g: n_in + c for c, g in enumerate(order)}

    def source(i: int) -> int:
        kind = genome.kind[i]
        return int(genome.ref[i]) if kind == INPUT else column[i if kind == NEURON else gene_of[int(genome.ref[i])]]

    plan = []
    for lv in range(max(level.values()) + 1):
        members = [g for g in order if level[g] == lv]
        start = column[members[0]]
        edges = [i for i, p in enumerate(parent) if p >= 0 and level[int(p)] == lv]
        acts = [int(genome.activation[g]) for g in members]
        n_lin, n_tanh = acts.count(0), acts.count(1)
        plan.append((torch.tensor([source(i) for i in edges], dtype=torch.long),
                     torch.tensor([column[int(parent[i])] - start for i in edges], dtype=torch.long),
                     torch.tensor(edges, dtype=torch.long), start, len(members), n_lin, n_tanh))
    outputs = torch.tensor(genome.output_genes(), dtype=torch.long)
    out_cols = torch.tensor([column[int(g)] for g in genome.output_genes()], dtype=torch.long)
    total = n_in + len(order)

    def forward(x: torch.Tensor, weights: torch.Tensor) -> torch.Tensor:
        population, batch = weights.shape[0], x.shape[0]
        values = x.new_empty(population, total, batch)
        values.narrow(1, 0, n_in).copy_(x.t())
        for src, target, genes, start, m, n_lin, n_tanh in plan:
            contrib = values.index_select(1, src).mul_(weights.index_select(1, genes).unsqueeze(-1))
            block = values.narrow(1, start, m).zero_().index_add_(1, target, contrib)
            block.narrow(1, n_lin, n_tanh).tanh_()
            block.narrow(1, n_lin + n_tanh, m - n_lin - n_tanh).sigmoid_()
        return values.index_select(1, out_cols).mul_(weights.index_select(1, outputs).unsqueeze(-1)).transpose(1, 2)

    return forward


def _tanh_times(hidden: int, population: int, batch: int, generator: torch.Generator) -> dict:
    """``torch.tanh_`` against the kernel's tanh on ``[population, hidden, batch]`` activations."""
    a = 2.0 * torch.randn(population, hidden, batch, generator=generator)
    work, minus_one = torch.empty_like(a), torch.tensor(-1.0)

    def exact() -> None:
        work.copy_(a).tanh_()

    def sigmoid_form() -> None:
        s = work.copy_(a).mul_(2.0).sigmoid_()  # the kernel's doubling is in the weights: its mul_ is not timed
        torch.add(minus_one, s, alpha=2, out=s)

    copy_s = timeit(lambda: work.copy_(a), min_time=0.2)
    double_s = timeit(lambda: work.copy_(a).mul_(2.0), min_time=0.2)
    exact_s = timeit(exact, min_time=0.2) - copy_s
    sigmoid_s = timeit(sigmoid_form, min_time=0.2) - double_s
    sigmoid_form()
    difference = float((work - torch.tanh(a)).abs().max())
    return dict(hidden=hidden, P=population, B=batch, tanh_ms=exact_s * 1e3, sigmoid_ms=sigmoid_s * 1e3,
                ratio=exact_s / sigmoid_s, max_difference=difference)


def _level(genome: Genome, g: int, parent: np.ndarray, gene_of: dict[int, int], memo: dict[int, int]) -> int:
    if g not in memo:
        deps = [i if genome.kind[i] == NEURON else gene_of[int(genome.ref[i])]
                for i in np.flatnonzero(parent == g) if genome.kind[i] in (NEURON, JUMPER_FORWARD)]
        memo[g] = 1 + max((_level(genome, int(d), parent, gene_of, memo) for d in deps), default=-1)
    return memo[g]


def _check_same(genome: Genome, rng: np.random.Generator) -> float:
    """Largest difference between our float64 network, neat-python and the gather kernel on a few samples."""
    x = rng.normal(size=(7, genome.n_inputs))
    ours = compile_genome(genome, dtype=torch.float64)(torch.tensor(x)).numpy()
    ff = neat_network(genome)
    theirs = np.array([ff.activate(row) for row in x.tolist()])
    gathered = gather_forward(genome)(torch.tensor(x), torch.tensor(genome.weights).unsqueeze(0))[0].numpy()
    error = max(float(np.abs(ours - theirs).max()), float(np.abs(ours - gathered).max()))
    if error > 1e-9:
        raise AssertionError(f"networks disagree by {error:g}")
    return error


def main() -> None:
    threads = torch.get_num_threads()
    # One intra-op thread: fitness evaluation runs one job per worker process (the executors), and on
    # a shared 2-core machine a 2-thread pool stalls for whole scheduler time slices on every parallel op.
    torch.set_num_threads(1)
    try:
        _measure()
    finally:
        torch.set_num_threads(threads)


def _measure() -> None:
    rng = np.random.default_rng(2024)
    generator = torch.Generator().manual_seed(2024)
    load = os.getloadavg()[0]
    rows, kernel_rows, tanh_rows = [], [], []
    for target in (54, 200):
        genome = grown_genome(rng, target)
        net = compile_genome(genome)
        error = _check_same(genome, rng)
        ff = neat_network(genome)
        samples = rng.normal(size=(NEAT_SAMPLES, genome.n_inputs)).tolist()
        per_sample = timeit(lambda: [ff.activate(s) for s in samples], min_time=0.3) / NEAT_SAMPLES
        shape = dict(weights=len(genome), hidden=genome.n_hidden, jumpers=genome.n_jumpers, levels=net.n_levels)
        print(f"{target}-weight network: {shape}, agrees with neat-python to {error:.1e}; "
              f"neat-python {per_sample * 1e6:.1f} us/sample", flush=True)
        for batch in BATCHES:
            x = torch.randn(batch, genome.n_inputs, generator=generator)
            for population in POPULATIONS:
                W = torch.tensor(genome.weights, dtype=torch.float32).expand(population, -1).contiguous()
                W += 0.1 * torch.randn(population, len(genome), generator=generator)
                with torch.inference_mode():
                    seconds = timeit(lambda: net(x, weights=W), min_time=0.3)
                ours, theirs = population / seconds, 1.0 / (per_sample * batch)
                rows.append(dict(shape, P=population, B=batch, ms_per_pass=seconds * 1e3, evals_per_s=ours,
                                 neat_evals_per_s=theirs, speedup=ours / theirs))
                print(f"  P={population:2d} B={batch:5d}: {seconds * 1e3:8.3f} ms/pass, {ours:9.1f} evals/s, "
                      f"{ours / theirs:7.0f}x neat-python", flush=True)
        x = torch.randn(1023, genome.n_inputs, generator=generator)
        W = torch.randn(15, len(genome), generator=generator)
        gather = gather_forward(genome)
        with torch.inference_mode():
            dense_s = timeit(lambda: net(x, weights=W), min_time=0.3)
            gather_s = timeit(lambda: gather(x, W), min_time=0.3)
        kernel_rows.append(dict(weights=len(genome), levels=net.n_levels, P=15, B=1023,
                                dense_ms=dense_s * 1e3, gather_ms=gather_s * 1e3, ratio=gather_s / dense_s))
        for population in (15, 45):
            tanh_rows.append(_tanh_times(genome.n_hidden, population, 1023, generator))

    headers = ["weights", "hidden", "levels", "P", "B", "ms/pass", "evals/s", "neat-python evals/s", "speedup"]
    table = markdown_table(headers, [[r["weights"], r["hidden"], r["levels"], r["P"], r["B"], r["ms_per_pass"],
                                      r["evals_per_s"], r["neat_evals_per_s"], f"{r['speedup']:.0f}x"] for r in rows])
    kernels = markdown_table(["weights", "levels", "P", "B", "dense ms/pass", "gather ms/pass", "gather / dense"],
                             [[r["weights"], r["levels"], r["P"], r["B"], r["dense_ms"], r["gather_ms"], r["ratio"]]
                              for r in kernel_rows])
    tanhs = markdown_table(["hidden", "P", "B", "torch.tanh_ ms", "sigmoid form ms", "tanh_ / sigmoid form",
                            "max difference"],
                           [[r["hidden"], r["P"], r["B"], r["tanh_ms"], r["sigmoid_ms"], r["ratio"],
                             f"{r['max_difference']:.1e}"] for r in tanh_rows])
    design = next(r for r in rows if r["weights"] < 100 and r["P"] == 15 and r["B"] == 1023)
    notes = (
        "One evaluation = one candidate network over all B samples (float32, `torch.inference_mode()`, best of 5, "
        "1 torch thread: one evaluation job per worker process). "
        "Networks: EANT-grown from the minimal 10-input/3-output start (tanh hidden neurons on random input subsets, "
        f"a few forward jumpers). neat-python: `FeedForwardNetwork` with the same topology and weights, timed on "
        f"{NEAT_SAMPLES} samples and scaled to B. Design point ({design['weights']} weights, P=15, B=1023): "
        f"{design['ms_per_pass']:.3f} ms/pass (target < 0.3), {design['speedup']:.0f}x neat-python (target >= 100x). "
        f"1-minute load average at the start: {load:.1f} (the 2 cores are shared with other jobs).\n\n"
        "Kernel choice (same run): dense per-level batched matmuls vs per-edge gathers.\n\n" + kernels
        + "\n\ntanh of the hidden neurons (same run): ``torch.tanh_`` against the kernel's ``sigmoid_`` and fused "
        "``2 s - 1`` (its input weights doubled as the weight buffer is filled: no extra pass), on activations "
        "``[P, hidden, B]`` drawn from N(0, 2^2); 'max difference' is the largest over those values (compare the ms/pass of the first table).\n\n" + tanhs
    )
    write_result("network", title="Compiled network throughput (population-batched fitness evaluation)",
                 command="python -m bench network", rows=rows + [dict(kernel=True, **r) for r in kernel_rows]
                 + [dict(activation="tanh", **r) for r in tanh_rows],
                 markdown=table, notes=notes)
