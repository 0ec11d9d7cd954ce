"""The fused closed-loop fitness: look-and-move steps of P candidates, a few per compiled call.

:meth:`ServoTask.closed_loop_fitness` with ``loop="stepwise"`` steps a network
and the kernel of ``servo_kernel.py`` K times from Python: every step writes
the poses and the next image's inputs of all candidate-task pairs to memory,
runs the network's batched matmuls, and the actuation errors as separate ops.
Here a step is one function of ``[P, s]`` planes: the camera's image of the
pose (plus that look's noise) makes the inputs, the network is written out
gene by gene (one multiply-add per gene, :class:`NetworkPlan`,
:func:`pass_source`), the command is actuated (per-task gain, per-move
noise), moved and projected by the same ``servo_kernel._errors`` geometry,
and eq. (1) is reduced over the tasks; :data:`STEPS_PER_CALL` such steps make
one compiled function, which ``torch.compile`` fuses into one loop over the
candidate-task pairs, only the pose (and recurrent state) written between
calls. Compiled once per network structure, first or later call, task count
and dtype (static shapes: minutes per structure on a cold cache);
``compiled=False`` runs the same code eagerly (tests, or where compiling is
unavailable). The numbers equal K explicit steps of the reference loop up to
rounding (a neuron's inputs are summed in another order than the matmuls').
"""

from __future__ import annotations

import functools
import types
import warnings
import weakref
from collections.abc import Callable
from dataclasses import dataclass

import torch
from torch import Tensor

from eant_torch.genome.compiler import CompiledNetwork
from eant_torch.tasks import camera, servo_kernel
from eant_torch.tasks.servo_kernel import INPUT_SCALE, _errors


@dataclass(frozen=True)
class NetworkPlan:
    """A :class:`CompiledNetwork`'s structure as the plane-wise pass reads it (hashable: one graph per plan).

    Columns are the network's neuron columns; each term ``(slot, source)``
    multiplies weight slot ``slot`` of the filled weight rows ``F [P,
    n_slots]`` by input ``source`` (``inputs``), recurrent state ``source``
    (``recurrent``) or neuron column ``source`` (``levels``); slots no gene
    fills are left out (they are zero).
    """

    n_neurons: int
    inputs: tuple[tuple[tuple[int, int], ...], ...]  # per column: (slot, input index)
    recurrent: tuple[tuple[tuple[int, int], ...], ...]  # per column: (slot, state index)
    levels: tuple[tuple[tuple[tuple[tuple[int, int], ...], ...], int, int, int, int, int], ...]
    # per level: (per member column: (slot, source column)), start, tanh_start, n_tanh, sigmoid_start, n_sigmoid
    outputs: tuple[tuple[int, int], ...]  # per output: (column, slot)
    state_columns: tuple[int, ...]

    @staticmethod
    def cached(net: CompiledNetwork) -> NetworkPlan:
        """:meth:`of` ``net``, made once per network object."""
        plan = _plans.get(net)
        if plan is None:
            plan = _plans[net] = NetworkPlan.of(net)
        return plan

    @staticmethod
    def of(net: CompiledNetwork) -> NetworkPlan:
        """The plan of ``net`` (read from its compiled layout: ``_slots``, ``_levels``, ``_rec``, ...)."""
        n, n_in = net.n_neurons, net.n_inputs
        used = sorted(set(net._slots.tolist()))
        inputs: list[list[tuple[int, int]]] = [[] for _ in range(n)]
        recurrent: list[list[tuple[int, int]]] = [[] for _ in range(n)]
        rec_lo, rec_rows, rec_offset = net._rec
        level_terms = [[[] for _ in range(lv.m)] for lv in net._levels]
        for slot in used:
            if slot < n * n_in:
                inputs[slot // n_in].append((slot, slot % n_in))
            elif net.n_state and rec_offset <= slot < rec_offset + rec_rows * net.n_state:
                row, source = divmod(slot - rec_offset, net.n_state)
                recurrent[rec_lo + row].append((slot, source))
            else:
                for terms, lv in zip(level_terms, net._levels):
                    if lv.k and lv.offset <= slot < lv.offset + lv.m * lv.k:
                        row, source = divmod(slot - lv.offset, lv.k)
                        terms[row].append((slot, lv.lo + source))
        levels = tuple((tuple(tuple(t) for t in terms), lv.start, lv.tanh_start, lv.n_tanh, lv.sigmoid_start,
                        lv.n_sigmoid) for terms, lv in zip(level_terms, net._levels))
        outputs = tuple((int(c), net._out_offset + d) for d, c in enumerate(net._output_columns.tolist()))
        return NetworkPlan(n_neurons=n, inputs=tuple(tuple(t) for t in inputs),
                           recurrent=tuple(tuple(t) for t in recurrent), levels=levels, outputs=outputs,
                           state_columns=tuple(int(c) for c in net._state_columns.tolist()))


_plans: weakref.WeakKeyDictionary[CompiledNetwork, NetworkPlan] = weakref.WeakKeyDictionary()


def filled_weights(net: CompiledNetwork, weights: Tensor) -> Tensor:
    """The weight rows ``[P, n_slots]`` as the network's kernel fills them (tanh inputs doubled)."""
    if net._has_tanh:
        weights = weights * net._weight_scale
    return weights.new_zeros(weights.shape[0], net._n_slots).index_add_(1, net._slots, weights)


def _sum_source(terms: tuple[tuple[int, int], ...], source: str) -> str | None:
    """Python source of ``sum_t F[:, slot_t, None] * source[t]`` (None for no terms)."""
    if not terms:
        return None
    return " + ".join(f"F[:, {slot}, None] * {source}[{index}]" for slot, index in terms)


def pass_source(plan: NetworkPlan) -> str:
    """Source of ``network_pass(F, x, state) -> (outputs, state)`` for ``plan``, one multiply-add per gene.

    ``F [P, n_slots]``: :func:`filled_weights`; ``x``: the input planes
    (``[s]`` or ``[P, s]`` each); ``state``: the state planes of the last
    step (None: zeros). The same sums as ``CompiledNetwork.step`` (tanh as
    ``2 sigmoid(2 a) - 1``, its weights doubled in ``F``), written out as
    literals so that compiling it installs no guards on the structure.
    """
    lines = ["def network_pass(F, x, state):", "    zero = F[:, :1] * 0.0"]
    defined: set[int] = set()

    def add(column: int, expression: str | None) -> None:
        if expression is None:
            return
        lines.append(f"    a{column} = " + (f"a{column} + {expression}" if column in defined else expression))
        defined.add(column)

    for column, terms in enumerate(plan.inputs):
        add(column, _sum_source(terms, "x"))
    if any(plan.recurrent):  # zero state (None) adds nothing
        for column, terms in enumerate(plan.recurrent):
            if terms and column not in defined:
                lines.append(f"    a{column} = zero")
                defined.add(column)
        lines.append("    if state is not None:")
        lines += [f"        a{column} = a{column} + {_sum_source(terms, 'state')}"
                  for column, terms in enumerate(plan.recurrent) if terms]
    for members, start, tanh_start, n_tanh, sigmoid_start, n_sigmoid in plan.levels:
        for row, terms in enumerate(members):
            column = start + row
            add(column, " + ".join(f"F[:, {slot}, None] * a{source}" for slot, source in terms) or None)
            if column not in defined:
                lines.append(f"    a{column} = zero")
                defined.add(column)
        lines += [f"    a{c} = torch.sigmoid(a{c}) * 2.0 - 1.0" for c in range(tanh_start, tanh_start + n_tanh)]
        lines += [f"    a{c} = torch.sigmoid(a{c})" for c in range(sigmoid_start, sigmoid_start + n_sigmoid)]
    outputs = ", ".join(f"a{column} * F[:, {slot}, None]" for column, slot in plan.outputs)
    state = ", ".join(f"a{column}" for column in plan.state_columns)
    lines.append(f"    return [{outputs}], [{state}]")
    return "\n".join(lines) + "\n"


def network_function(plan: NetworkPlan) -> Callable[..., tuple[list[Tensor], list[Tensor]]]:
    """:func:`pass_source` of ``plan`` as a function (cached per plan)."""
    if plan not in _passes:
        namespace: dict[str, object] = {"torch": torch}
        exec(compile(pass_source(plan), f"<network pass {len(_passes)}>", "exec"), namespace)  # noqa: S102
        _passes[plan] = namespace["network_pass"]  # type: ignore[assignment]
    return _passes[plan]


_passes: dict[NetworkPlan, Callable[..., tuple[list[Tensor], list[Tensor]]]] = {}


def _image_inputs(seen: list[Tensor], target: Tensor, noise: Tensor | None, dof: int, dtype: torch.dtype
                  ) -> list[Tensor]:
    """Input planes of the image ``seen + noise`` (``servo_kernel._step_inputs``, unstacked)."""
    sensed = seen if noise is None else [f + noise[k] for k, f in enumerate(seen)]
    planes = [target[k] - f for k, f in enumerate(sensed)]
    if dof == 3:
        planes += [((sensed[a] - sensed[b]) ** 2 + (sensed[a + 1] - sensed[b + 1]) ** 2).sqrt()
                   for a, b in ((0, 4), (2, 6))]
    else:
        planes += sensed
    return [(plane * INPUT_SCALE).to(dtype) for plane in planes]


def _project(points: Tensor, offset: Tensor | None, focal: Tensor | None) -> list[Tensor]:
    """The clamped image planes ``(u1, v1, u2, ...)`` of the pose ``points [3M, ...]`` moved by ``offset``."""
    f = camera.FOCAL_LENGTH if focal is None else focal
    seen = []
    for j in range(len(points) // 3):
        x, y, z = points[3 * j], points[3 * j + 1], points[3 * j + 2]
        if offset is not None:
            x, y, z = x - offset[0], y - offset[1], z - offset[2]
        inverse = f / z.clamp_min(camera.MIN_DEPTH)
        seen += [(x * inverse).clamp(-camera.FEATURE_LIMIT_X, camera.FEATURE_LIMIT_X),
                 (y * inverse).clamp(-camera.FEATURE_LIMIT_Y, camera.FEATURE_LIMIT_Y)]
    return seen


def _one_step(network: Callable[..., tuple[list[Tensor], list[Tensor]]], shared_depth: bool,
              task_log_floor: float | None, filled: Tensor,
              inputs: Tensor | None, state: Tensor | None, points: Tensor, offset: Tensor | None, target: Tensor,
              focal: Tensor | None, gain: Tensor | None, move_noise: Tensor | None, feature_noise: Tensor | None,
              seen: list[Tensor] | None = None) -> tuple[Tensor, list[Tensor], list[Tensor], list[Tensor]]:
    """One look-and-move step of ``P`` candidates: eq. (1) ``[P]`` and the planes of the new pose, state and image.

    With ``task_log_floor`` (mm) the step's value is instead the mean over the
    tasks of ``-log(max(RMS_i, floor))``, each task's own log error.

    The camera looks at the pose (``inputs [n_inputs, s]`` given: the start
    image's; else the image of ``points`` moved by ``offset``, plus
    ``feature_noise [2M, s]``; ``seen``: that image's planes where the last
    step made them), the network commands, the robot actuates
    (``gain [dof, s]``, ``move_noise [dof, s]`` in controller units) and moves.
    The pose: 3 DOF the translation so far ``[3, P, s]`` (``points`` stay the
    start poses ``[3M, s]``), 6 DOF the moved points ``[3M, P, s]``.
    ``filled [P, n_slots]``: :func:`filled_weights` (the network's dtype);
    ``state``: ``n_state`` planes (None: zeros); the rest in the simulation dtype.
    """
    dtype = filled.dtype
    if inputs is not None:
        x = list(inputs.unbind(0))
    else:
        dof = 3 if offset is not None else 6
        image = _project(points, offset, focal) if seen is None else seen
        x = _image_inputs(image, target, feature_noise, dof, dtype)
    outputs, new_state = network(filled, x, state)
    commands = [y.to(target.dtype) for y in outputs]
    if gain is not None:
        commands = [c * gain[d] for d, c in enumerate(commands)]
    if move_noise is not None:
        commands = [c + move_noise[d] for d, c in enumerate(commands)]
    shape = (filled.shape[0], target.shape[-1])
    commands = [c.expand(shape) for c in commands]
    errors, pose, image = _errors(commands, points, target, shared_depth, focal, keep=True, offset=offset)
    if task_log_floor is None:
        value = -errors.mean(dim=-1).sqrt()
    else:  # -log(max(sqrt(e), floor)) = -log(max(e, floor^2)) / 2
        value = errors.clamp_min(task_log_floor * task_log_floor).log().mean(dim=-1) * -0.5
    return value, [p.expand(shape) for p in pose], [s.expand(shape) for s in new_state], image


def loop_steps(network: Callable[..., tuple[list[Tensor], list[Tensor]]], shared_depth: bool, dof: int,
               task_log_floor: float | None, filled: Tensor,
               inputs: Tensor | None, state: Tensor | None, points: Tensor, offset: Tensor | None, target: Tensor,
               focal: Tensor | None, gain: Tensor | None, move_noise: list[Tensor | None],
               feature_noise: list[Tensor | None]) -> tuple[Tensor, Tensor, Tensor | None]:
    """``len(move_noise)`` look-and-move steps (:func:`_one_step`): eq. (1) ``[n, P]``, the pose, the state.

    ``task_log_floor``: None, eq. (1); a floor (mm), the mean per-task log error instead (:func:`_one_step`).

    ``inputs``: the first step's (the start image's) or None; ``move_noise[j]``,
    ``feature_noise[j]``: step j's move and image noise (``feature_noise[0]``
    unused with ``inputs``). The pose and state are stacked (``[3, P, s]`` or
    ``[3M, P, s]``; ``[n_state, P, s]`` or None) as the next call reads them.
    """
    planes = None if state is None else list(state.unbind(0))
    fitness, image = [], None
    for j, moves in enumerate(move_noise):  # the image of a step is the next one's (no projecting twice)
        value, pose, planes, image = _one_step(network, shared_depth, task_log_floor, filled,
                                               inputs if j == 0 else None, planes,
                                               points, offset, target, focal, gain, moves, feature_noise[j], image)
        fitness.append(value)
        if dof == 3:  # planes between the steps of a call: nothing stacked (no buffer) until the end
            offset = pose
        else:
            points = pose
        planes = planes or None
    return (torch.stack(fitness), torch.stack(list(offset if dof == 3 else points)),  # type: ignore[arg-type]
            None if planes is None else torch.stack(planes))


STEPS_PER_CALL = 2  # look-and-move steps per compiled call: the pose stays in registers in between

_compiled: dict[tuple[object, ...], Callable[..., tuple[Tensor, Tensor, Tensor | None]]] = {}


def _step_function(plan: NetworkPlan, compiled: bool) -> Callable[..., tuple[Tensor, Tensor, Tensor | None]]:
    """:func:`loop_steps` for ``plan``: compiled once per plan, with a code object of its own (torch.compile
    keeps at most 8 graphs per code object: first and later steps, task counts, dtypes)."""
    network = network_function(plan)
    if not (compiled and servo_kernel.compile_enabled()):
        return functools.partial(loop_steps, network)
    if plan not in _compiled:
        name = f"servo_loop_{len(_compiled)}"
        code = loop_steps.__code__.replace(co_name=name, co_qualname=name)
        function = types.FunctionType(code, loop_steps.__globals__, name)
        _compiled[plan] = functools.partial(torch.compile(function, fullgraph=True, dynamic=False), network)
    return _compiled[plan]


def fused_closed_loop(plan: NetworkPlan, steps: int, shared_depth: bool, compiled: bool, filled: Tensor,
                      inputs: Tensor, rows: Tensor, target: Tensor, focal: Tensor | None, gain: Tensor | None,
                      move_noise: list[Tensor | None], feature_noise: list[Tensor | None], *,
                      task_log_floor: float | None = None) -> Tensor:
    """Eq. (1) ``[K, P]`` after each of ``K = steps`` steps: :func:`loop_steps` on :data:`STEPS_PER_CALL` steps a call.

    With ``task_log_floor`` (mm), each step's mean over the tasks of ``-log(max(RMS_i, floor))`` instead.

    ``inputs [n_inputs, s]``: the start image's network inputs; ``rows [3M,
    s]``, ``target [2M, s]``, ``focal [s]``: the kernel's columns
    (``MoveErrors``); ``move_noise[k] [dof, s]``: move k's noise in controller
    units, ``feature_noise[k] [2M, s]``: look k's image noise (entry 0
    unused). A failure to compile falls back to the eager steps.
    """
    step = _step_function(plan, compiled)
    dof = len(plan.outputs)
    pose, state, fitness = None, None, []
    for look in range(0, steps, STEPS_PER_CALL):
        end = min(look + STEPS_PER_CALL, steps)
        points = rows if dof == 3 or pose is None else pose
        offset = pose if dof == 3 else None
        arguments = (filled, inputs if look == 0 else None, state, points, offset, target, focal, gain,
                     move_noise[look:end], feature_noise[look:end])
        try:
            value, pose, state = step(shared_depth, dof, task_log_floor, *arguments)
        except Exception as error:  # no C++ compiler, unsupported platform, ...
            if step.func is loop_steps:  # type: ignore[attr-defined]
                raise
            servo_kernel._compile_failed = True
            first_line = (str(error).splitlines() or [""])[0][:200]
            warnings.warn(f"torch.compile failed ({type(error).__name__}: {first_line}); the closed loop runs "
                          f"eagerly (slower).", RuntimeWarning, stacklevel=2)
            step = _step_function(plan, False)
            value, pose, state = step(shared_depth, dof, task_log_floor, *arguments)
        fitness.append(value)
    return torch.cat(fitness)
