"""A network's topology as a picture (matplotlib, the ``plot`` extra)."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from matplotlib.figure import Figure

from eant_torch.genome.linear import INPUT, JUMPER_FORWARD, JUMPER_RECURRENT, NEURON, Genome


def neuron_levels(genome: Genome) -> dict[int, int]:
    """Neuron id -> level (1 + the deepest neuron it reads at this step; inputs are level 0)."""
    neurons = np.flatnonzero(genome.kind == NEURON)
    return dict(zip(genome.ref[neurons].tolist(), (genome.levels[neurons] + 1).tolist()))


def draw_network(genome: Genome, *, input_names: Sequence[str] | None = None, title: str = "") -> Figure:
    """The network as a layered graph: inputs at the bottom, outputs on top.

    Tree edges are solid, forward jumpers dashed, recurrent jumpers dotted;
    width grows with |weight|, colour gives the sign (blue +, red -).
    """
    levels = neuron_levels(genome)
    outputs = {int(genome.ref[i]) for i in genome.output_genes()}
    top = max(levels.values()) + 1
    for nid in outputs:  # outputs on one row at the top
        levels[nid] = top
    rows: dict[int, list[int]] = {}
    for nid, lv in sorted(levels.items(), key=lambda kv: (kv[1], kv[0])):
        rows.setdefault(lv, []).append(nid)
    position = {("N", nid): ((k + 1) / (len(row) + 1), lv) for lv, row in rows.items() for k, nid in enumerate(row)}
    for i in range(genome.n_inputs):
        position[("I", i)] = ((i + 1) / (genome.n_inputs + 1), 0)

    figure = Figure(figsize=(max(6.0, 0.5 * genome.n_inputs), 1.2 + 1.1 * top))
    ax = figure.add_subplot()
    parent = genome.parents()
    scale = max(1e-9, float(np.max(np.abs(genome.weights))))
    for i in range(len(genome)):
        p = int(parent[i])
        if p < 0:
            continue
        kind, ref = int(genome.kind[i]), int(genome.ref[i])
        source = ("I", ref) if kind == INPUT else ("N", ref)
        (x0, y0), (x1, y1) = position[source], position[("N", int(genome.ref[p]))]
        w = float(genome.weights[i])
        style = {NEURON: "-", INPUT: "-", JUMPER_FORWARD: "--", JUMPER_RECURRENT: ":"}[kind]
        colour = "tab:blue" if w >= 0 else "tab:red"
        width = 0.4 + 2.6 * abs(w) / scale
        if kind == JUMPER_RECURRENT:
            ax.annotate("", xy=(x1, y1), xytext=(x0, y0), arrowprops=dict(
                arrowstyle="->", linestyle=style, color=colour, lw=width, connectionstyle="arc3,rad=0.6"))
        else:
            ax.plot([x0, x1], [y0, y1], linestyle=style, color=colour, lw=width, alpha=0.7, zorder=1)
    for (kind, key), (x, y) in position.items():
        label = (input_names[key] if input_names else f"x{key}") if kind == "I" else f"N{key}"
        face = "lightgrey" if kind == "I" else ("gold" if key in outputs else "white")
        ax.scatter([x], [y], s=420, c=face, edgecolors="black", zorder=2)
        ax.text(x, y, label, ha="center", va="center", fontsize=7, zorder=3)
    ax.set_xlim(0, 1)
    ax.set_ylim(-0.6, top + 0.6)
    ax.axis("off")
    ax.set_title(title or f"{len(genome)} weights, {genome.n_hidden} hidden, {genome.n_jumpers} jumpers", fontsize=9)
    figure.tight_layout()
    return figure

