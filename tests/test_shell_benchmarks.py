"""The shell's two timing scripts (docs/shell_cost.md) run, and what they time does not change the result."""
import json
import re
import subprocess
import sys
from pathlib import Path

from conftest import child_env

ROOT = Path(__file__).resolve().parent.parent
ENV = child_env(OPENBLAS_NUM_THREADS="1")


def test_shell_iteration_times_one_and_two_threads_on_the_same_load_path(tmp_path):
    out = tmp_path / "shell_iteration.json"
    done = subprocess.run([sys.executable, "benchmarks/shell_iteration.py", "--ctrl", "24", "--steps", "1",
                           "--threads", "1", "2", "--out", str(out)], cwd=ROOT, env=ENV, capture_output=True,
                          text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    one, two = json.loads(out.read_text())["records"]
    assert (one["threads"], two["threads"]) == (1, 2)
    # the second thread only overlaps the element products: the same iterations and state, bit for bit
    assert one["iterations"] == two["iterations"] > 0 and one["axial_um"] == two["axial_um"]


def test_shell_threads_pairs_one_tangent_on_two_blocks():
    done = subprocess.run([sys.executable, "benchmarks/shell_threads.py", "--ctrl", "24", "--repeat", "1"],
                          cwd=ROOT, env=ENV, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    assert "24x24: 2 blocks" in done.stdout
    ratio = re.search(r"paired: median ([0-9.]+)", done.stdout)
    assert ratio is not None and float(ratio.group(1)) > 0, done.stdout
