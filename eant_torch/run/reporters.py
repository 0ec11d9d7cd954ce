"""Reporters: loop events -> history.jsonl, TensorBoard, artefacts, checkpoints, progress.

Each is a :class:`~eant_torch.search.exploration.Reporter` (neat-python style: the
loop calls its hooks ``on_start``, ``on_generation_start``,
``on_exploitation_progress``, ``on_job_done``, ``on_generation_end`` and
``on_end``; a reporter overrides the ones it needs). Logging, progress and
checkpoints live here, not in the algorithm.
"""

from __future__ import annotations

import io
import json
import sys
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from eant_torch.run.checkpoint import atomic_write_bytes, atomic_write_text, save_checkpoint
from eant_torch.search.exploration import ExplorationState, Member, Reporter

HISTORY = "history.jsonl"
MEMBERS = "members.jsonl"
BEST = "best.json"


def write_jsonl(path: Path, rows: Sequence[dict[str, Any]]) -> None:
    """Rewrite a JSON-lines file whole, atomically."""
    atomic_write_text(path, "".join(json.dumps(row) + "\n" for row in rows))


class HistoryWriter(Reporter):
    """``history.jsonl`` (one line per complete generation) and ``members.jsonl`` (every member made).

    Both are rewritten from the state, so a resumed run never repeats a line.
    """

    def __init__(self, *, run_dir: Path):
        self.run_dir = Path(run_dir)

    def on_start(self, state: ExplorationState | None) -> None:
        self._write(state)

    def on_generation_end(self, state: ExplorationState, newborn: Sequence[Member]) -> None:
        self._write(state)

    def _write(self, state: ExplorationState | None) -> None:
        write_jsonl(self.run_dir / HISTORY, state.history if state else [])
        write_jsonl(self.run_dir / MEMBERS, state.lineage if state else [])


class CheckpointWriter(Reporter):
    """``checkpoint.json`` after each generation whose evaluation is complete."""

    def __init__(self, *, run_dir: Path, fingerprint: dict[str, Any]):
        self.run_dir, self.fingerprint = Path(run_dir), fingerprint

    def on_generation_end(self, state: ExplorationState, newborn: Sequence[Member]) -> None:
        save_checkpoint(self.run_dir, state, fingerprint=self.fingerprint)


class BestWriter(Reporter):
    """``best.json`` (``eant-genome/1`` with its record), the exported module, a topology picture.

    "Best" is the champion: the member that solved the task, if one did
    (pole balancing), otherwise the one with the best train fitness. Each file
    is written whole or not at all, ``best.json`` last, so a ``best.json`` that
    names the champion means the other two are its own; a resumed run rewrites
    all three if ``best.json`` does not name the checkpoint's champion.
    """

    def __init__(self, *, run_dir: Path, export: bool = True):
        self.run_dir, self.export = Path(run_dir), export
        self._best_id: int | None = None

    def on_start(self, state: ExplorationState | None) -> None:
        if state is None:
            return
        if self._saved_id() == state.champion.id:
            self._best_id = state.champion.id
        else:  # killed between the checkpoint and best.json: bring them in line
            self._write(state.champion, state.generation)

    def on_generation_end(self, state: ExplorationState, newborn: Sequence[Member]) -> None:
        best = state.champion
        if best.id == self._best_id and (self.run_dir / BEST).exists():
            return
        self._write(best, state.generation)

    def _saved_id(self) -> int | None:
        try:
            record = json.loads((self.run_dir / BEST).read_text()).get("record", {})
        except (OSError, ValueError, AttributeError):
            return None
        return record.get("id") if isinstance(record, dict) else None

    def _write(self, best: Member, generation: int) -> None:
        if self.export:
            export_champion(best, self.run_dir / "best_network.pt2")
        png = topology_png(best)
        if png is not None:
            atomic_write_bytes(self.run_dir / "best_topology.png", png)
        text = json.dumps(best.genome.to_dict(record=best.record(), generation=generation), indent=1) + "\n"
        atomic_write_text(self.run_dir / BEST, text)
        self._best_id = best.id


def export_champion(best: Member, path: Path) -> None:
    """The champion as a ``torch.export`` program at ``path``, written whole or not at all."""
    from eant_torch.genome.compiler import compile_genome, export_network

    buffer = io.BytesIO()
    export_network(compile_genome(best.genome), buffer)
    atomic_write_bytes(path, buffer.getvalue())


class TensorBoardReporter(Reporter):
    """Scalars grouped by prefix (``fitness/``, ``topology/``, ``<optimiser>/``, ``perf/``)."""

    def __init__(self, *, run_dir: Path, config_text: str, optimiser: str):
        self.log_dir = Path(run_dir) / "tensorboard"
        self.config_text, self.optimiser = config_text, optimiser
        self.writer = None

    def on_start(self, state: ExplorationState | None) -> None:
        from torch.utils.tensorboard import SummaryWriter

        next_step = 0 if state is None else state.generation + 1
        # purge_step drops events a killed run wrote past its last checkpoint
        self.writer = SummaryWriter(str(self.log_dir), purge_step=next_step if state else None)
        if state is None:
            self.writer.add_text("config", "```yaml\n" + self.config_text + "\n```", 0)

    def on_generation_end(self, state: ExplorationState, newborn: Sequence[Member]) -> None:
        row, step, add = state.history[-1], state.generation, self.writer.add_scalar
        add("fitness/best_train", row["best_train"], step)
        add("fitness/mean_train", row["mean_train"], step)
        if row["best_test"] is not None:
            add("fitness/best_test", row["best_test"], step)
            add("fitness/max_test", row["max_test"], step)
        add("topology/weights", row["best_weights"], step)
        add("topology/hidden", row["best_hidden"], step)
        add("topology/jumpers", row["best_jumpers"], step)
        add("topology/mean_weights", float(np.mean([len(m.genome) for m in state.population])), step)
        if newborn:
            for key in ("generations", "sigma", "fevals"):
                values = [m.stats.get(key, m.fevals if key == "fevals" else None) for m in newborn]
                values = [v for v in values if isinstance(v, (int, float))]
                if values:
                    add(f"{self.optimiser}/{key}", float(np.mean(values)), step)
        add("perf/wall_seconds", row["wall_seconds"], step)
        if row["fevals_per_second"] is not None:
            add("perf/fevals_per_second", row["fevals_per_second"], step)
        add("perf/fevals", row["fevals"], step)
        png = topology_png(state.best)
        if png is not None:
            add_png(self.writer, "topology/best_network", png, step)
        self.writer.flush()

    def on_end(self, state: ExplorationState) -> None:
        if self.writer is not None:
            self.writer.close()


class ProgressBars(Reporter):
    """Progress bars: the run (with an ETA), the running generation's jobs, and the running exploitation.

    On a terminal they are tqdm bars: the run's counts fitness evaluations
    against ``max_fevals`` when the run has a budget, else generations against
    ``generations``, so its ETA is the budget's; the exploitation bar (in-process
    executors only) counts CMA-ES generations against what its stop criteria
    allow (``exploitation_budget``, the most generations one exploitation takes,
    and the job's share of the budget at the rate seen so far). Otherwise (CI,
    logs, pipes) one plain line per finished generation, so the output stays readable.
    """

    def __init__(self, *, generations: int, exploitation_budget: int | None = None, max_fevals: int | None = None,
                 stream: Any = None, enabled: bool = True):
        self.generations, self.stream, self.enabled = generations, stream or sys.stderr, enabled
        self.exploitation_budget = exploitation_budget  # generations of one exploitation at most (for the ETA)
        self.max_fevals = max_fevals
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self.bar, self.best, self.started = None, None, 0.0
        self.job_bar, self.job_slot = None, None
        self.run_bar = None
        self.fevals = 0  # the run's evaluations at the start of this generation
        self.done_fevals = 0  # of this generation's finished jobs, as their progress reports showed
        self.job_fevals = 0  # of the running job so far

    @property
    def bars(self) -> bool:
        return self.enabled and self.tty

    def _tqdm(self, **kwargs: Any) -> Any:
        from tqdm import tqdm

        return tqdm(file=self.stream, dynamic_ncols=True, **kwargs)

    def on_start(self, state: ExplorationState | None) -> None:
        if state is not None:
            self.best, self.fevals = state.best.fitness, state.fevals
            self._line(f"resuming after generation {state.generation} (best train {self.best:.4f})")
        if self.bars:
            budget = self.max_fevals is not None
            done = (state.fevals if budget else state.generation + 1) if state is not None else 0
            self.run_bar = self._tqdm(total=self.max_fevals if budget else self.generations + 1,
                                      initial=min(done, self.max_fevals) if budget else done,
                                      desc="run", unit=" fevals" if budget else " gen", unit_scale=budget,
                                      position=0, leave=False)

    def on_generation_start(self, generation: int, n_jobs: int) -> None:
        self.started = time.perf_counter()
        self.done_fevals = self.job_fevals = 0
        if self.bars:
            self.bar = self._tqdm(total=n_jobs, desc=f"generation {generation}/{self.generations}", unit="job",
                                  position=1, leave=False)

    def on_exploitation_progress(self, generation: int, offspring: Any, info: Mapping[str, float]) -> None:
        """A bar for the running exploitation (in-process executors only)."""
        if not self.bars:
            return
        if self.job_bar is None or self.job_slot != offspring.slot:
            self._close_job_bar()
            self.job_slot = offspring.slot
            self.job_bar = self._tqdm(total=self.exploitation_budget, desc=f"  exploiting slot {offspring.slot}",
                                      unit="gen", position=2, leave=False)
        done, fevals = int(info["generation"]), int(info["fevals"])
        total = self._job_total(done, fevals, offspring.max_fevals)
        if total is not None and total != self.job_bar.total:
            self.job_bar.total = total
        self.job_bar.set_postfix(fevals=f"{fevals:,}", best=f"{info['best']:.4f}", refresh=False)
        self.job_bar.update(done - self.job_bar.n)
        self.job_fevals = fevals
        self._update_run_bar(self.fevals + self.done_fevals + fevals)

    def _job_total(self, done: int, fevals: int, share: int | None) -> int | None:
        """The generations the running exploitation may take: its cap, or fewer if its share of the
        budget runs out first at the evaluations per generation seen so far."""
        total = self.exploitation_budget
        if share is not None and done > 0 and fevals > 0:
            by_budget = done + max(0, -(-(share - fevals) * done // fevals))
            total = by_budget if total is None else min(total, by_budget)
        return None if total is None else max(total, done)

    def _close_job_bar(self) -> None:
        if self.job_bar is not None:
            self.job_bar.close()
            self.job_bar = None

    def _update_run_bar(self, fevals: int) -> None:
        if self.run_bar is not None and self.max_fevals is not None:
            self.run_bar.update(min(fevals, self.max_fevals) - self.run_bar.n)

    def on_job_done(self, generation: int, offspring: Any, results: Sequence[Any]) -> None:
        self._close_job_bar()
        self.done_fevals += self.job_fevals
        self.job_fevals = 0
        if results:
            top = max(r.fitness for r in results)
            self.best = top if self.best is None else max(self.best, top)
        if self.bar is not None:
            self.bar.set_postfix(best=f"{self.best:.4f}", refresh=False)
            self.bar.update(1)

    def on_generation_end(self, state: ExplorationState, newborn: Sequence[Member]) -> None:
        if self.bar is not None:
            self.bar.close()
            self.bar = None
        self.fevals = state.fevals
        if self.run_bar is not None:
            if self.max_fevals is not None:
                self._update_run_bar(state.fevals)
            else:
                self.run_bar.update(state.generation + 1 - self.run_bar.n)
            self.run_bar.set_postfix(best=f"{state.best.fitness:.4f}", refresh=False)
        row = state.history[-1]
        test = "" if row["best_test"] is None else f"  test {row['best_test']:.4f}"
        self._line(f"generation {state.generation}/{self.generations}: best train {row['best_train']:.4f}{test}"
                   f"  mean {row['mean_train']:.4f}  weights {row['best_weights']}  hidden {row['best_hidden']}"
                   f"  fevals {row['fevals']:,}  {time.perf_counter() - self.started:.1f}s")

    def on_end(self, state: ExplorationState) -> None:
        self._close_job_bar()
        if self.run_bar is not None:
            self.run_bar.close()
            self.run_bar = None

    def _line(self, text: str) -> None:
        if not self.enabled:
            return
        if self.run_bar is not None:  # above the bars, which tqdm redraws below it
            from tqdm import tqdm

            tqdm.write(text, file=self.stream)
        else:
            print(text, file=self.stream, flush=True)


def close_bars() -> None:
    """Close every progress bar still drawn (an interrupted run's), so that what follows starts a clean line."""
    if "tqdm" not in sys.modules:
        return
    from tqdm import tqdm

    for bar in list(getattr(tqdm, "_instances", ())):
        bar.close()


_drawn: list[Any] = [None, None]  # the last member drawn, its PNG


def topology_png(member: Member, *, label: str = "member") -> bytes | None:
    """The member's topology picture as PNG bytes (None without matplotlib), drawn once per member.

    ``best_topology.png`` and TensorBoard show the same picture, and the best
    member often stays the same for generations: a drawing costs about 0.5 s.
    ``label`` names the member in the title (``"NEAT genome"`` for the control).
    """
    if _drawn[0] is not member:
        figure = _topology_figure(member, f"{label} {member.id}: train {member.fitness:.4f}")
        png = None if figure is None else figure_png(figure)
        _drawn[:] = [member, png]
    return _drawn[1]


def figure_png(figure: Any) -> bytes:
    """A matplotlib figure as PNG bytes (100 dpi), for an atomic write or a TensorBoard image."""
    buffer = io.BytesIO()
    figure.savefig(buffer, format="png", dpi=100)
    return buffer.getvalue()


def add_png(writer: Any, tag: str, png: bytes, step: int) -> None:
    """A PNG as a TensorBoard image."""
    from matplotlib.image import imread

    writer.add_image(tag, imread(io.BytesIO(png)), step, dataformats="HWC")


def _topology_figure(member: Member, title: str) -> Any:
    try:
        from eant_torch.genome.drawing import draw_network
    except ImportError:  # matplotlib (the `plot` extra) not installed: no pictures
        return None
    return draw_network(member.genome, title=title)
