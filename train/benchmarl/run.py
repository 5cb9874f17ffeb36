"""BenchMARL's Hydra entry point with the navenv tasks: ``python -m train.benchmarl.run
algorithm=mappo task=navenv/paper [task.max_cycles=50 experiment.max_n_frames=20000 ...]``.

The same as ``benchmarl/run.py`` (its ``conf`` folder, its ``config.yaml``, every override of
the BenchMARL docs), after :func:`train.benchmarl.task.register` and with this package's
``conf`` folder (``task/navenv/*.yaml``) on Hydra's search path. BenchMARL's defaults are its
own (3M frames, 10 envs, wandb and csv loggers): set ``experiment.loggers=[csv]`` without wandb.
"""

from __future__ import annotations

import sys
from pathlib import Path

import benchmarl
import hydra
from benchmarl.hydra_config import load_experiment_from_hydra
from hydra.core.hydra_config import HydraConfig
from omegaconf import DictConfig

from train.benchmarl.task import CONF_DIR, register

__all__ = ["hydra_experiment", "main"]

BENCHMARL_CONF = str(Path(benchmarl.__file__).resolve().parent / "conf")
register()


@hydra.main(version_base=None, config_path=BENCHMARL_CONF, config_name="config")
def hydra_experiment(cfg: DictConfig) -> None:
    """Run the experiment of the Hydra config (``benchmarl.run.hydra_experiment``)."""
    task_name = HydraConfig.get().runtime.choices.task
    experiment = load_experiment_from_hydra(cfg, task_name=task_name)
    experiment.run()


def main(argv=None) -> None:
    """Run :func:`hydra_experiment` on ``argv``, with navenv's configs on Hydra's search path."""
    args = list(sys.argv[1:] if argv is None else argv)
    if not any(a.startswith("hydra.searchpath") for a in args):
        args.append(f"hydra.searchpath=[file://{CONF_DIR}]")
    sys.argv = [sys.argv[0], *args]
    hydra_experiment()


if __name__ == "__main__":
    from navenv import log_to_stderr

    log_to_stderr()  # the one-off compile notice, and the library's log lines
    main()
