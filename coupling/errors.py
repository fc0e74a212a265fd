"""Run failures that are not bad input: the run stopped before its last load step."""


class RunFailed(RuntimeError):
    """A run stopped before its last load step; every converged step is already on disk."""
