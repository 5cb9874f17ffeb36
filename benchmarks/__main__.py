"""``python -m benchmarks``: run the suite (see :mod:`benchmarks.suite`)."""

from benchmarks.suite import main

if __name__ == "__main__":
    raise SystemExit(main())
