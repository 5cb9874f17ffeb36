"""``python -m train.benchmarl``: see :mod:`train.benchmarl.cli`."""

from navenv import log_to_stderr  # first: a cold kernel cache is announced at once
from train.benchmarl.cli import main

log_to_stderr()
main()
