"""`python -m coupling.plot_child`: coupling.outputs.DiametersPlotter's child. It imports matplotlib first, while
the run that started it computes, then reads one JSON request {path, steps, load_label, options} from stdin and
draws it with plot_diameters."""
import json
import signal
import sys
from pathlib import Path

# a Ctrl-C (SIGINT) or a `timeout` (SIGTERM) reaches the whole process group: the run records its stop and still has
# this child draw its plot, so neither may end it, from the first line on (matplotlib's import takes 0.7 s; a
# SIGTERM there made the run's stop a traceback, "the plotting process failed: exit code -15"). It ends with the run:
# its stdin closes.
for _signal in (signal.SIGINT, signal.SIGTERM):
    signal.signal(_signal, signal.SIG_IGN)

import matplotlib  # noqa: E402

matplotlib.use("Agg")
import matplotlib.pyplot  # noqa: E402,F401  (the import this process exists to get out of the run's way)

from coupling.outputs import plot_diameters  # noqa: E402

if __name__ == "__main__":
    request = json.load(sys.stdin)
    plot_diameters(Path(request.pop("path")), **request)
