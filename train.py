"""Hydra entry point: ``python train.py +experiment=cmaes_few`` (see README and conf/)."""

import os
import sys

# numpy's BLAS (used inside pycma) with several threads is about 5x slower for
# CMA-ES-sized matrices on a small machine; set before numpy is imported.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import hydra  # noqa: E402
from hydra.core.hydra_config import HydraConfig  # noqa: E402
from omegaconf import DictConfig  # noqa: E402

from eant_torch.config import register_resolvers, register_schema  # noqa: E402

register_schema()
register_resolvers()


@hydra.main(config_path="conf", config_name="config", version_base="1.3")
def main(cfg: DictConfig) -> None:
    from eant_torch.training import main as run

    runtime = HydraConfig.get().runtime
    code = run(cfg, runtime.output_dir, task_name=runtime.choices.get("task"))
    if code:
        sys.exit(code)


if __name__ == "__main__":
    main()
