"""The README's code blocks run as written.

- ``python`` blocks: each executed in a fresh interpreter from a scratch directory that sees the checkout's
  ``cases/`` (the tour writes ``runs/tour`` there); the ``jax.grad`` example is run by
  tests/test_differentiable.py, which checks its derivatives;
- unlabelled command blocks: every line run as a shell command from that directory, a ``jaxdem run`` or
  ``jaxdem sweep`` line with its duration cut to one chunk (``--set run.duration=...``, one snapshot): the
  commands, paths and options are the README's, only the simulated time is shorter;
- the ``sh`` set-up block: each ``make`` target exists (``make -n``; the suite itself is ``make test``).
"""
import os
import shlex
import subprocess
import sys

import pytest

from helpers import readme_blocks

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
BIN = os.path.dirname(sys.executable)
pytestmark = pytest.mark.slow


@pytest.fixture
def scratch(tmp_path):
    os.symlink(os.path.join(ROOT, "cases"), tmp_path / "cases")
    return tmp_path


def _env():
    return dict(os.environ, PATH=BIN + os.pathsep + os.environ.get("PATH", ""), PYTHONPATH=ROOT,
                JAX_PLATFORMS="cpu")


PYTHON_BLOCKS = [b for b in readme_blocks("python") if "jax.grad(" not in b]  # the gradient's: test_differentiable


@pytest.mark.parametrize("k", range(len(PYTHON_BLOCKS)))
def test_python_block_runs(k, scratch):
    block = PYTHON_BLOCKS[k]
    run = subprocess.run([sys.executable, "-c", block], cwd=scratch, env=_env(), capture_output=True, text=True,
                         timeout=600)
    assert run.returncode == 0, block + "\n" + run.stderr[-3000:]
    if "run_case(" in block:  # the tour: its run left its files and printed its four numbers
        assert (scratch / "runs" / "tour" / "analysis.json").is_file()
        numbers = [float(v) for v in run.stdout.split()[-4:]]
        assert 0.3 < numbers[0] < 0.7 and 0.3 < numbers[1] < 0.7 and 1.0 <= numbers[2] < 1.2 and numbers[3] > 2


def _command_lines():
    for block in readme_blocks(""):
        for line in block.splitlines():
            line = line.split("  #")[0].strip()
            if line:
                yield line


def _shortened(line):
    """The line, a run or sweep of a case with its duration cut to one chunk of its own (one snapshot)."""
    args = shlex.split(line)
    if args[0] != "jaxdem" or args[1] not in ("run", "sweep"):
        return args
    from jaxdem.host.config import load_case
    case = load_case(os.path.join(ROOT, args[2]))
    one_chunk = case["run"]["chunk_steps"] * case.resolved.dt
    return args + ["--set", f"run.duration={one_chunk!r}", "--set", "run.snapshots=1"]


@pytest.mark.parametrize("line", list(_command_lines()))
def test_command_line_runs(line, scratch):
    args = _shortened(line)
    run = subprocess.run(args, cwd=scratch, env=_env(), capture_output=True, text=True, timeout=600)
    assert run.returncode == 0, line + "\n" + run.stderr[-3000:]
    if "--out" in args:
        out = scratch / args[args.index("--out") + 1]
        assert (out / ("sweep.json" if args[1] == "sweep" else "summary.json")).is_file()


def test_setup_block_names_make_targets():
    (block,) = readme_blocks("sh")
    targets = [line.split()[1] for line in block.splitlines() if line.startswith("make ")]
    assert targets == ["demo", "test", "notebooks", "docs", "test-fast"]
    for t in targets:
        dry = subprocess.run(["make", "-n", t], cwd=ROOT, capture_output=True, text=True)
        assert dry.returncode == 0, (t, dry.stderr)
