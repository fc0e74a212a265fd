"""The two ways a run ends early: bad input (SceneError, exit 2) and a run that stopped (RunFailed)."""


class SceneError(ValueError):
    """Bad scene input; the message is one line naming the key and value."""


class RunFailed(RuntimeError):
    """A run stopped before its last load step; every converged step is already on disk."""
