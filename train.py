"""Hydra entry point: ``python train.py +experiment=cmaes_few`` (see README and conf/)."""

import os
import sys

# numpy's BLAS (used inside pycma) with several threads is about 5x slower for
# CMA-ES-sized matrices on a small machine; set before numpy is imported.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import hydra  # noqa: E402
from hydra.core.hydra_config import HydraConfig  # noqa: E402
from omegaconf import DictConfig  # noqa: E402

from eant_torch.run.config import ConfigError, precheck, register_resolvers, register_schemas  # noqa: E402

CONF = os.path.join(os.path.dirname(os.path.abspath(__file__)), "conf")

register_schemas()
register_resolvers()


@hydra.main(config_path="conf", config_name="config", version_base="1.3")
def main(cfg: DictConfig) -> None:
    from eant_torch.run.training import main as run

    search = None  # EANT
    if cfg.get("neat") is not None:  # the NEAT control (conf/experiment/neat.yaml)
        from eant_torch.controls.neat_search import NeatSearch

        search = NeatSearch()
    hydra_config = HydraConfig.get()
    runtime = hydra_config.runtime
    code = run(cfg, runtime.output_dir, task_name=runtime.choices.get("task"), search=search,
               overrides=list(hydra_config.overrides.task))  # for the command that continues an interrupted run
    if code:
        sys.exit(code)


if __name__ == "__main__":
    try:
        precheck(CONF, sys.argv[1:])
    except ConfigError as error:
        print(f"error: {error}", file=sys.stderr)
        sys.exit(2)
    except KeyboardInterrupt:  # Ctrl-C before the run started (during imports and checks)
        print("interrupted: no generation saved yet", file=sys.stderr)
        sys.exit(130)
    try:
        main()
    except KeyboardInterrupt:  # Ctrl-C before the run started (while Hydra composes the config)
        print("interrupted: no generation saved yet", file=sys.stderr)
        sys.exit(130)
