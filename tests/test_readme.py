"""Every command the README shows runs (issue 23, item 4), checked cheaply: each `python -m MODULE` answers
--help, each `make` target exists, and each scene file, `--set` override and data file it names resolves as the run
would read it (so a key the scene's method does not read fails here). The Python example runs in test_api.py."""
import re
import shlex
import subprocess
import sys
from pathlib import Path

import pytest

from coupling.scene import load_scene

ROOT = Path(__file__).resolve().parent.parent
README = (ROOT / "README.md").read_text()


def _commands() -> list[list[str]]:
    commands = []
    for block in re.findall(r"```sh\n(.*?)```", README, re.S):
        for line in block.replace("\\\n", " ").splitlines():
            line = line.split(" #")[0].strip()
            if line:
                commands.append(shlex.split(line))
    return commands


def _module(tokens: list[str]) -> tuple[str, list[str]] | None:
    """(module, its arguments) of `[mpirun -n N] .venv/bin/python -m MODULE ...`, None for other commands."""
    if tokens[0] == "mpirun":
        tokens = tokens[3:]
    if tokens[0].endswith("python") and tokens[1] == "-m":
        return tokens[2], tokens[3:]
    return None


COMMANDS = _commands()
MODULES = sorted({m[0] for m in map(_module, COMMANDS) if m})


def test_the_readme_shows_commands():
    assert len(COMMANDS) >= 10 and {"coupling.run", "studies.fit", "studies.refinement"} <= set(MODULES)


@pytest.mark.parametrize("module", MODULES)
def test_every_module_the_readme_runs_answers_help(module):
    done = subprocess.run([sys.executable, "-m", module, "--help"], cwd=ROOT, capture_output=True, text=True,
                          timeout=120)
    assert done.returncode == 0 and "usage" in done.stdout, done.stderr[-2000:]


@pytest.mark.parametrize("tokens", [c for c in COMMANDS if c[0] == "make"], ids=" ".join)
def test_every_make_target_exists(tokens):
    targets = re.findall(r"^([\w-]+):", (ROOT / "Makefile").read_text(), re.M)
    assert tokens[1] in targets


def _scene_and_overrides(args: list[str]):
    scene, overrides, data, skip = None, [], [], False
    for k, arg in enumerate(args):
        if skip:
            skip = False
            continue
        if arg == "--set":
            overrides.append(args[k + 1])
            skip = True
        elif arg == "--data":
            data.append(args[k + 1])
            skip = True
        elif arg.startswith("--"):
            skip = k + 1 < len(args) and not args[k + 1].startswith("--") and arg not in ("--quick", "--overwrite")
        elif arg.endswith(".toml"):
            scene = arg
    return scene, overrides, data


@pytest.mark.parametrize("tokens", [c for c in COMMANDS if (_module(c) or ("",))[0] in
                                    ("coupling.run", "studies.fit", "studies.synthetic")], ids=" ".join)
def test_every_scene_command_resolves(tokens):
    module, args = _module(tokens)
    if "--resume" in args:
        return  # continues a folder's stored scene
    scene, overrides, data = _scene_and_overrides(args)
    resolved = load_scene(ROOT / (scene or "scenes/electrodeformation.toml"), overrides)
    assert resolved["scene"]["effects"]
    for path in data:
        assert (ROOT / path).is_file(), path


def test_every_file_the_readme_links_exists():
    for target in re.findall(r"\]\(([^)#]+)\)", README):
        assert (ROOT / target).exists(), target
