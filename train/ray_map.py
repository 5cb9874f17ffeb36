"""Independent jobs as Ray Tune trials: ``RayMap(...)(fn, jobs)`` is ``[fn(j) for j in jobs]``
run on a local Ray or a cluster, each job a trial with its own CPUs, retried when its worker
dies (``max_failures``).

``fn`` and the jobs travel to the workers by pickle (``fn`` must be a module-level function);
each result comes back pickled in the trial's one report. Results come back in the jobs' order,
and a job is a pure function of its arguments (the tools seed every job), so the outcome equals
the serial map's, whatever the cluster or the retries. ``train.tune --ray`` runs its searches and
validations through it; ``train.sweep`` has its own trials (rows written as they finish, resume).
"""

from __future__ import annotations

import base64
import os
import pickle
import time
from pathlib import Path

from navenv.errors import NavenvError

__all__ = ["RayMap", "RayMapError", "connect"]


class RayMapError(NavenvError, RuntimeError):
    """A job failed on every attempt Ray Tune gave it."""


def connect(address: str | None = None, num_cpus: int | None = None, *,
            log_to_driver: bool = True) -> bool:  # fmt: skip
    """Join the cluster at ``address`` (or ``RAY_ADDRESS``), or start a local Ray with
    ``num_cpus`` (this machine's by default); a Ray already initialised in the process is used.
    True when this call started it, so that the caller shuts it down."""
    import ray

    if ray.is_initialized():
        return False
    address = address or os.environ.get("RAY_ADDRESS") or None
    if address:
        ray.init(address=address, log_to_driver=log_to_driver)
    else:
        ray.init(num_cpus=num_cpus or os.cpu_count(), include_dashboard=False,
                 log_to_driver=log_to_driver)  # fmt: skip
    return True


def _trainable(config: dict, fn=None, jobs=None, plugins=()) -> None:
    from ray import tune

    from navenv.plugins import load_plugins

    load_plugins(plugins)  # the driver's registrations, on whatever node this runs
    out = fn(jobs[config["job"]])
    tune.report({"payload": base64.b64encode(pickle.dumps(out)).decode("ascii")})


class RayMap:
    """Runs jobs as Ray Tune trials (module docstring).

    ``address``: a cluster's (or ``RAY_ADDRESS``); None starts a local Ray with ``num_cpus``
    (this machine's by default) when none runs in the process. Ray is joined on the first call
    and left by :meth:`close` (or the ``with`` block's end) when this object started it.
    ``storage`` is where Tune keeps its experiment folders (a shared file system on a cluster).
    """

    def __init__(self, *, address: str | None = None, num_cpus: int | None = None,
                 cpus_per_job: int = 1, max_failures: int = 2, storage=None,
                 name: str = "navenv", verbose: int = 0, plugins=None) -> None:  # fmt: skip
        self.address = address
        self.num_cpus = num_cpus
        self.cpus_per_job = int(cpus_per_job)
        self.max_failures = int(max_failures)
        self.storage = Path(storage or Path("runs") / "ray").resolve()
        self.name = name
        self.verbose = int(verbose)
        from navenv.plugins import loaded_plugins

        #: Plug-in modules every trial imports first (default: those loaded in this process).
        self.plugins = list(loaded_plugins() if plugins is None else plugins)
        self.calls = 0
        self._started = False

    def __enter__(self) -> RayMap:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def close(self) -> None:
        """Shut down the Ray this object started (a joined cluster keeps running)."""
        if self._started:
            import ray

            ray.shutdown()
            self._started = False

    def __call__(self, fn, jobs: list) -> list:
        """``[fn(job) for job in jobs]``, each job one Ray Tune trial (in the order of ``jobs``)."""
        if not jobs:
            return []
        from ray import tune

        self._started = connect(self.address, self.num_cpus, log_to_driver=False) or self._started
        self.calls += 1
        keys = [f"{k:04d}" for k in range(len(jobs))]
        trainable = tune.with_resources(
            tune.with_parameters(_trainable, fn=fn, jobs=dict(zip(keys, jobs, strict=True)),
                                 plugins=self.plugins),
            {"cpu": self.cpus_per_job},
        )
        tuner = tune.Tuner(
            trainable,
            param_space={"job": tune.grid_search(keys)},
            run_config=tune.RunConfig(
                name=f"{self.name}-{time.strftime('%Y%m%d-%H%M%S')}-{os.getpid()}-"
                     f"{self.calls}",
                storage_path=str(self.storage), verbose=self.verbose,
                failure_config=tune.FailureConfig(max_failures=self.max_failures),
            ),
        )  # fmt: skip
        grid = tuner.fit()
        out = {}
        for res in grid:
            if res.error is not None:
                raise RayMapError(
                    f"{fn.__name__}: job {res.config['job']} failed after "
                    f"{self.max_failures + 1} attempts: {res.error!r}"
                )
            out[res.config["job"]] = pickle.loads(base64.b64decode(res.metrics["payload"]))
        return [out[k] for k in keys]
