"""SimulationError, importable without starting Taichi (the CLI reports it)."""


class SimulationError(RuntimeError):
    """The run cannot go on; the message says what tripped, where, when, and what to try."""
