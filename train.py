"""Hydra entry point: ``python train.py +experiment=cmaes_few`` (see README and conf/)."""

import sys

import hydra
from hydra.core.hydra_config import HydraConfig
from omegaconf import DictConfig

from eant_torch.config import register_resolvers, register_schema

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
