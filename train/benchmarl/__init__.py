"""BenchMARL tasks for navenv (issue 20): see :mod:`train.benchmarl.task` and the CLI
``python -m train.benchmarl`` (:mod:`train.benchmarl.cli`). Needs the optional extra
``benchmarl``."""
