"""`python -m coupling.plot_child`: coupling.outputs.DiametersPlotter's child. It imports matplotlib first, while
the run that started it computes, then reads one JSON request {path, steps, load_label, options} from stdin and
draws it with plot_diameters."""
import json
import signal
import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot  # noqa: E402,F401  (the import this process exists to get out of the run's way)

from coupling.outputs import plot_diameters  # noqa: E402

if __name__ == "__main__":
    # a Ctrl-C reaches the whole process group: the run records its stop and still has this child draw its plot
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    request = json.load(sys.stdin)
    plot_diameters(Path(request.pop("path")), **request)
