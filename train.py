"""Hydra entry point: ``python train.py +experiment=cmaes_few``."""

import sys


def main() -> int:
    print("train.py: the EANT training loop is not built yet (issue 4); nothing to run.")
    return 0


if __name__ == "__main__":
    sys.exit(main())
