"""The project's speed measurements (issue 3): ``python -m benchmarks [--quick] [--only ROWS]``.

Every figure is a ratio against a named peer measured in the same run, on the same machine, with
the best (smallest) time of several interleaved repeats (``time.perf_counter``), because the
machine is shared and noisy. The rows:

=============  =================================================================================
``env_api``    env steps/s through the PettingZoo API (paper scenario, both action modes) vs
               MPE2 ``simple_spread_v3`` (N = 3) and vs a bare ParallelEnv without physics
``core``       batched core agent-substeps/s (B = 1024, scalar agents, 1 and 2 threads) vs a bare
               numba RK4 kernel on the same layout and sparsity
``scale``      cost per agent-substep for N = 100 .. 10,000 on ring, grid, random geometric
``reference``  the paper's 10 s experiment vs the independent ``solve_ivp`` reference
``compile``    first-call compile time of the kernel (cold cache) and warm import + first call
``ppo``        PPO env steps/s on this env vs PPO on CartPole-v1 (same sub-envs and network)
``torchrl``    agent-steps/s of the batched TorchRL env (B = 64) vs TorchRL's PettingZooWrapper
               around ``navenv.parallel_env()`` (both action modes; needs the extra ``torchrl``)
``plugins``    a plug-in trigger rule (stateless, and with a state) and a compiled uncertainty
               term vs the built-ins they equal, and a ``Callback`` term vs the compiled one
=============  =================================================================================

Results go to ``benchmarks/results/latest.md`` / ``latest.json`` and the scale plot to
``benchmarks/results/scale.png``. Timing never belongs in a test; ``tests/test_benchmarks_smoke.py``
only checks that the quick suite runs and writes finite numbers.
"""

ROW_NAMES = ("env_api", "core", "scale", "reference", "compile", "ppo", "torchrl", "plugins")

__all__ = ["ROW_NAMES"]
