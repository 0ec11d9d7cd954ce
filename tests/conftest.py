"""Shared pytest configuration: hypothesis profiles sized for a 2-core CI machine."""

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # as train.py: single-threaded BLAS for pycma
# The servo kernel runs eagerly in the tests, in-process and in the train.py subprocesses they start:
# compiling it costs every process seconds (a fresh machine, tens of seconds), which was 40 % of the
# suite. The tests marked ``compiled`` run it compiled: those of tests/test_servo_kernel.py, which check
# every compiled kind against the eager kernel, and a train.py run of cmaes_few as a user starts it.
# ``EANT_TORCH_COMPILE=1 pytest`` runs every test compiled.
os.environ.setdefault("EANT_TORCH_COMPILE", "0")

import pytest  # noqa: E402

from hypothesis import HealthCheck, settings  # noqa: E402

# ci (the default): the same examples on every run and machine, a failure's blob printed to reproduce it.
# fuzz (`make fuzz`): fresh random examples, many of them (tests/test_fuzz.py reads its counts from
# EANT_FUZZ_GENOMES and EANT_FUZZ_CHECKPOINTS). thorough: more examples of every property test.
settings.register_profile(
    "ci", max_examples=60, deadline=None, derandomize=True, print_blob=True,
    suppress_health_check=[HealthCheck.too_slow],
)
settings.register_profile(
    "fuzz", max_examples=10_000, deadline=None, print_blob=True,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large, HealthCheck.filter_too_much],
)
settings.register_profile("thorough", max_examples=1000, deadline=None, print_blob=True)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "ci"))


def _elementwise_is_shape_invariant() -> bool:
    """Whether torch's pow, atan2 and sigmoid give the same bits in a long and in a short tensor.

    Elementwise ops run vectorised on the body of a tensor and scalar on its tail; on some CPUs
    (seen on an AMD EPYC with torch 2.13.0) the two paths differ in the last bit, so a value's
    bits depend on the shape of the batch it is computed in. The tests marked ``float_bits`` pin
    exact bits (batch-shape invariance, or values recorded on an Intel Xeon where both paths
    agree) and cannot hold there.
    """
    import torch

    for dtype in (torch.float32, torch.float64):
        x = torch.linspace(0.01, 4.0, 300, dtype=dtype)
        for op in (lambda v: v**1.5, lambda v: torch.atan2(v, v + 1), torch.sigmoid):
            if not torch.equal(op(x), torch.cat([op(x[i : i + 3]) for i in range(0, 300, 3)])):
                return False
    return True


def pytest_configure(config) -> None:
    config.addinivalue_line("markers", "float_bits: pins exact float bits (batch-shape invariance or recorded values)")
    config.addinivalue_line("markers", "compiled: runs the servo kernel compiled (the other tests run it eagerly)")


@pytest.fixture(autouse=True)
def _servo_kernel_compiled_if_marked(request, monkeypatch) -> None:
    """``EANT_TORCH_COMPILE=1`` for a test marked ``compiled``, and for the processes it starts."""
    if request.node.get_closest_marker("compiled"):
        monkeypatch.setenv("EANT_TORCH_COMPILE", "1")


def pytest_collection_modifyitems(config, items) -> None:
    for item in items:  # compiling the kernel costs each test process tens of seconds on a fresh machine
        if item.get_closest_marker("compiled"):
            item.add_marker(pytest.mark.slow)
    # the slow tests first: pytest-xdist hands tests out in this order, so none of them is left for the end
    items.sort(key=lambda item: item.get_closest_marker("slow") is None)
    if _elementwise_is_shape_invariant():
        return
    reason = "on this CPU, vectorised and scalar elementwise ops differ in the last bit (see conftest)"
    for item in items:
        if item.get_closest_marker("float_bits"):
            item.add_marker(pytest.mark.xfail(reason=reason, strict=False))
