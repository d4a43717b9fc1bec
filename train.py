"""Train the UAV swarm with DDPG: `python train.py --num-envs 4096`.

The command lives in `uavdef_jax.train` (installed as `uavdef-train`); this file
keeps `python train.py ...` working from a checkout. `python train.py --help`
lists the options.
"""

import sys

from uavdef_jax.train import main, parse_args

__all__ = ["main", "parse_args"]

if __name__ == "__main__":
    sys.exit(main())
