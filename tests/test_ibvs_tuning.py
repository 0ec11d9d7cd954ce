"""Interaction-matrix controllers as practitioners tune them: gains, tuning, and the closed loop's measures."""

from __future__ import annotations

import math

import pytest
import torch

from eant_torch.tasks.baselines import (
    AdaptiveGain,
    ConstantGain,
    TUNING_SPLITS,
    InteractionController,
    TwoLevelGain,
    adaptive_grid,
    closed_loop,
    interaction_motion,
    tune_gain,
    tuning_subset,
    two_level_grid,
)
from eant_torch.tasks.servo import ServoTask

REAL = {"feature_noise": 1.0, "focal_error": 0.05, "gain_error": 0.03, "move_noise": 0.1}  # servo3dof_real.yaml


@pytest.fixture(scope="module")
def real3() -> ServoTask:
    """A realistic 3 DOF training subset, small enough for several closed loops per test."""
    task = ServoTask(dof=3, split="train", compiled=False, **REAL)
    return tuning_subset(task, 150, seed=0)


def test_adaptive_gain_against_a_hand_computation() -> None:
    gain = AdaptiveGain(at_zero=4.0, at_infinity=0.4, slope=30.0)  # ViSP's tutorial values
    norms = torch.tensor([0.0, 0.01, 0.1, 1.0], dtype=torch.float64)
    expected = [3.6 * math.exp(-30.0 * x / 3.6) + 0.4 for x in (0.0, 0.01, 0.1, 1.0)]
    torch.testing.assert_close(gain(norms), torch.tensor(expected, dtype=torch.float64), rtol=1e-15, atol=0.0)
    assert float(gain(norms[:1])) == 4.0  # lambda_0 at zero error
    # the derivative at zero is -slope
    eps = 1e-7
    assert abs(float((gain(torch.tensor([eps], dtype=torch.float64)) - 4.0) / eps) + 30.0) < 1e-4
    low_near_goal = AdaptiveGain(at_zero=0.3, at_infinity=1.0, slope=-5.0)
    values = low_near_goal(torch.tensor([0.0, 0.1, 0.3], dtype=torch.float64))
    assert abs(float(values[0]) - 0.3) < 1e-15 and 0.3 < float(values[1]) < float(values[2]) < 1.0
    assert ConstantGain(0.5)(norms).tolist() == [0.5] * 4


def test_two_level_gain_switches_at_the_seen_rms_error() -> None:
    gain = TwoLevelGain(far=0.8, near=0.4, switch=0.05)
    # ||e|| over the 8 coordinates of 4 markers: RMS per marker = ||e|| / 2
    norms = torch.tensor([0.0, 0.099, 0.1, 0.101, 2.0], dtype=torch.float64)
    assert gain(norms).tolist() == [0.4, 0.4, 0.4, 0.8, 0.8]
    assert gain(norms).dtype == torch.float64 and gain.label() == "0.8/0.4@0.05"
    with pytest.raises(ValueError, match="two-level gain switch"):
        TwoLevelGain(far=0.8, near=0.4, switch=0.0)
    grid = two_level_grid((0.5, 1.0), (0.5,), (0.1,))
    assert grid == [TwoLevelGain(far=1.0, near=0.5, switch=0.1)]
    assert TUNING_SPLITS["hard"] == "hard_train" and TUNING_SPLITS["test"] == "train"


def test_gains_reject_bad_values() -> None:
    with pytest.raises(ValueError, match="gain must be a finite number > 0"):
        ConstantGain(0.0)
    with pytest.raises(ValueError, match="at_infinity"):
        AdaptiveGain(at_zero=1.0, at_infinity=-0.1, slope=1.0)
    with pytest.raises(ValueError, match="sign of at_zero - at_infinity"):
        AdaptiveGain(at_zero=0.3, at_infinity=1.0, slope=5.0)  # would grow without bound
    grid = adaptive_grid((0.5, 1.0), (2.0,))
    assert [(g.at_zero, g.at_infinity, g.slope) for g in grid] == [(0.5, 1.0, -2.0), (1.0, 0.5, 2.0)]


def test_controller_applies_the_gain_of_the_seen_error(real3: ServoTask) -> None:
    gain = AdaptiveGain(at_zero=1.0, at_infinity=0.3, slope=2.0)
    seen = real3.sense(real3.start_features)
    u = InteractionController(task=real3, mode="desired_depth", gain=gain)(
        real3.inputs, points=real3.marker_points, features=seen)
    norm = torch.linalg.vector_norm(real3.desired_features - seen, dim=-1)
    expected = gain(norm)[:, None] * interaction_motion(real3, "desired_depth", features=seen)
    torch.testing.assert_close(u, expected, rtol=1e-12, atol=0.0)


def test_tuning_picks_the_best_gain_on_a_small_grid(real3: ServoTask) -> None:
    grid = [ConstantGain(0.05), ConstantGain(0.5), ConstantGain(1.0),
            AdaptiveGain(at_zero=0.5, at_infinity=1.0, slope=-5.0)]
    results = [closed_loop(real3, InteractionController(task=real3, mode="mean_matrix", gain=g), steps=6)
               for g in grid]

    def key(r):  # success first, then fewer mean steps
        return r.success_rate, -(math.inf if r.mean_steps is None else r.mean_steps)

    best = max(range(len(grid)), key=lambda i: (key(results[i]), -i))
    gain, result = tune_gain(real3, "mean_matrix", grid, steps=6)
    assert gain == grid[best] and result.success_rate == results[best].success_rate
    # the same loop; its float sums may round differently in the last bit (see conftest's float_bits)
    assert result.mean_steps == pytest.approx(results[best].mean_steps, rel=1e-12)
    assert result.final_rms == pytest.approx(results[best].final_rms, rel=1e-9)
    assert results[0].success_rate < result.success_rate  # a gain of 0.05 cannot converge in 6 steps


def test_success_at_k_is_monotone_and_ends_at_the_success_rate(real3: ServoTask) -> None:
    for gain in (ConstantGain(0.5), ConstantGain(1.2)):
        result = closed_loop(real3, InteractionController(task=real3, mode="coarse_depth", gain=gain), steps=10)
        assert len(result.success_at) == 10
        assert all(a <= b for a, b in zip(result.success_at, result.success_at[1:]))
        assert result.success_at[-1] == result.success_rate
        assert result.worst_final_rms >= result.p95_final_rms >= result.median_final_rms
        assert 0 <= result.worst_task < real3.n_tasks
        assert max(result.lost_rate, result.close_rate, result.invalid_rate) <= result.bad_rate


def test_success_at_k_against_a_hand_count(real3: ServoTask) -> None:
    """success@k from the per-step errors: succeeded, and below the threshold at every step from k on."""
    controller = InteractionController(task=real3, mode="desired_depth", gain=0.5)
    result = closed_loop(real3, controller, steps=5)
    points, features, errors, ever_bad = real3.marker_points, real3.start_features, [], torch.zeros(real3.n_tasks, dtype=torch.bool)
    for look in range(5):
        seen = real3.sense(features, look)
        u = controller(real3.observe(seen).float(), points=points, features=seen)
        points, features, bad = real3.step(u, points, look)
        ever_bad |= bad > 0
        errors.append((features - real3.desired_features).square().unflatten(-1, (-1, 2)).sum(-1).mean(-1).sqrt())
    below = torch.stack(errors) < result.threshold  # [K, s]
    success = below[-1] & ~ever_bad
    for k in range(1, 6):
        expected = int((success & below[k - 1:].all(dim=0)).sum()) / real3.n_tasks
        assert result.success_at[k - 1] == expected


@pytest.mark.parametrize(("argv", "message"), [
    (["--tune"], "--tune needs --closed-loop K"),
    (["--closed-loop", "3", "--adaptive", "1,0.3"], "--adaptive must be L0,LINF,SLOPE"),
    (["--closed-loop", "3", "--adaptive", "0.3,1,5"], "sign of at_zero - at_infinity"),
    (["--closed-loop", "3", "--gain", "0"], "--gain"),
    (["--closed-loop", "3", "--two-level", "0.8,0.4"], "--two-level must be FAR,NEAR,SWITCH"),
])
def test_cli_refuses_bad_gain_arguments(argv: list[str], message: str, capsys) -> None:
    from eant_torch.cli.baselines import main

    with pytest.raises(SystemExit) as exit_info:
        main(["--task", "servo3dof", *argv])
    assert exit_info.value.code == 2
    assert message in capsys.readouterr().err
