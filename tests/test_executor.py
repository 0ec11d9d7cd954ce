"""Executors: the same run on serial, process pool and a real local Ray; lost workers; failing jobs."""

from __future__ import annotations

import os
import signal
import sys
import threading
import time
from pathlib import Path

import pytest

from eant_torch.executors import JobError, ProcessExecutor, RayExecutor, SerialExecutor
from eant_torch.exploitation.cmaes import CMAES
from eant_torch.search.exploration import Exploration
from eant_torch.genome.mutation import StructuralMutation
from eant_torch.tasks.regression import RegressionTask

ray = pytest.importorskip("ray")
TASK = RegressionTask.tanh_target(n_samples=64, n_inputs=3, n_outputs=2, seed=1)


@pytest.fixture(scope="module")
def local_ray():
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    yield
    ray.shutdown()


def run_exploration(executor, generations: int = 2, backend: str = "cholesky"):
    exploration = Exploration(
        task=TASK, test_task=TASK, exploiter=CMAES(max_generations=40, backend=backend), executor=executor, seed=11,
        population=4,
        mutation=StructuralMutation(p_add_subnetwork=1.0, p_add_forward=1.0, p_remove_forward=0.5, input_fraction=0.5),
    )
    return exploration.run(generations)


def stable(state):
    rows = [{k: v for k, v in r.items() if k not in ("wall_seconds", "fevals_per_second")} for r in state.history]
    lineage = [{**r, "stats": {k: v for k, v in r["stats"].items() if not k.endswith("_seconds")}}
               for r in state.lineage]
    return rows, state.best.genome.to_dict(), lineage


@pytest.fixture(scope="module")
def serial_result():
    return stable(run_exploration(SerialExecutor()))


def test_process_pool_gives_the_serial_result(serial_result) -> None:
    with ProcessExecutor(workers=2) as executor:
        assert stable(run_exploration(executor)) == serial_result


@pytest.mark.slow  # every backend; the default one alone: test_ray_gives_the_serial_result
@pytest.mark.parametrize("backend", ["pycma"])  # eigen shares the default's batched state
def test_every_backend_gives_the_same_result_on_every_executor(local_ray, serial_result, backend) -> None:
    reference = stable(run_exploration(SerialExecutor(), backend=backend))
    assert reference != serial_result  # another backend, another float trail
    assert {m["stats"]["backend"] for m in reference[2]} == {backend}
    with ProcessExecutor(workers=2) as executor:
        assert stable(run_exploration(executor, backend=backend)) == reference
    with RayExecutor() as executor:
        assert stable(run_exploration(executor, backend=backend)) == reference


@pytest.mark.slow  # a process pool and a Ray cluster started
def test_ray_gives_the_serial_result(serial_result, local_ray) -> None:
    with RayExecutor() as executor:
        assert executor.workers == 2
        assert stable(run_exploration(executor)) == serial_result


@pytest.mark.slow  # worker processes killed and respawned
def test_a_killed_worker_has_its_job_rerun_and_the_result_is_unchanged(serial_result) -> None:
    executor = ProcessExecutor(workers=2)
    killed: list[int] = []

    def kill_one_worker() -> None:
        deadline = time.time() + 60
        while time.time() < deadline and not killed:
            pids = executor.worker_pids()
            if pids:
                time.sleep(0.3)  # let the workers start on their jobs
                os.kill(pids[0], signal.SIGKILL)
                killed.append(pids[0])
            time.sleep(0.02)

    threading.Thread(target=kill_one_worker, daemon=True).start()
    with executor:
        result = stable(run_exploration(executor))
    assert killed, "no worker was killed"
    assert result == serial_result


def crash_once(marker: str, value: int) -> int:
    """Kill this worker process the first time it runs (a lost worker), succeed afterwards."""
    path = Path(marker)
    if not path.exists():
        path.write_text("crashed")
        os._exit(1)
    return value * 2


def fail_on_one(value: int) -> int:
    if value == 1:
        raise ArithmeticError(f"bad value {value}")
    return value


@pytest.mark.slow  # a Ray cluster started and a worker killed
def test_ray_reruns_a_job_whose_worker_died(local_ray, tmp_path) -> None:
    from ray import cloudpickle  # Ray's own copy: functions of this test module travel by value

    cloudpickle.register_pickle_by_value(sys.modules[__name__])
    try:
        with RayExecutor() as executor:
            results = dict(executor.run(crash_once, [(str(tmp_path / "marker"), i) for i in range(4)]))
    finally:
        cloudpickle.unregister_pickle_by_value(sys.modules[__name__])
    assert results == {i: 2 * i for i in range(4)}
    assert (tmp_path / "marker").exists()


@pytest.mark.slow  # worker processes killed and respawned
def test_process_pool_reruns_a_job_whose_worker_died(tmp_path) -> None:
    with ProcessExecutor(workers=2) as executor:
        results = dict(executor.run(crash_once, [(str(tmp_path / "marker"), i) for i in range(4)]))
    assert results == {i: 2 * i for i in range(4)}


@pytest.mark.slow  # worker processes killed and respawned
def test_a_worker_killed_between_two_runs_is_replaced() -> None:
    """The pool notices the dead worker only when the next run submits: that run still completes."""
    with ProcessExecutor(workers=2) as executor:
        assert dict(executor.run(fail_on_one, [(0,), (2,)])) == {0: 0, 1: 2}
        pid = executor.worker_pids()[0]
        os.kill(pid, signal.SIGKILL)
        deadline = time.time() + 30
        while pid in executor.worker_pids() and time.time() < deadline:
            time.sleep(0.05)
        time.sleep(0.5)  # the pool's manager thread marks itself broken
        assert dict(executor.run(fail_on_one, [(3,), (4,), (5,)])) == {0: 3, 1: 4, 2: 5}


@pytest.mark.parametrize("kind", ["serial", pytest.param("process", marks=pytest.mark.slow),
                                  pytest.param("ray", marks=pytest.mark.slow)])
def test_a_failing_job_is_reported_with_its_index(kind, request) -> None:
    if kind == "ray":
        request.getfixturevalue("local_ray")
        from ray import cloudpickle

        cloudpickle.register_pickle_by_value(sys.modules[__name__])
        request.addfinalizer(lambda: cloudpickle.unregister_pickle_by_value(sys.modules[__name__]))
    executor = {"serial": SerialExecutor, "process": lambda: ProcessExecutor(workers=2), "ray": RayExecutor}[kind]()
    with executor, pytest.raises(JobError, match="job 1 failed: ArithmeticError: bad value 1"):
        list(executor.run(fail_on_one, [(0,), (1,), (2,)]))


def test_bad_executor_settings() -> None:
    with pytest.raises(ValueError, match="workers"):
        ProcessExecutor(workers=0)
    with pytest.raises(ValueError, match="max_restarts"):
        ProcessExecutor(max_restarts=-1)
