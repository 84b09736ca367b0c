"""I/O, command line, benchmarks and (later) inference jobs around the `models` package."""

__version__ = "0.1.0"
