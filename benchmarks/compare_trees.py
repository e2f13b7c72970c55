"""End states of one case run by two source trees, compared (not a timed test).

Each tree runs the case's first ``--steps`` steps through its driver (insertion included, into a
temporary directory) in a process of its own (``PYTHONPATH`` = the tree); the particles' end positions are
compared: the largest difference over the volume-equivalent radius, and whether they are bitwise equal.
Used to show that a change of the step keeps the physics (e.g. the paper's floor and lid as walls).

    python benchmarks/compare_trees.py --a /path/to/old/checkout --b . --case cases/mini/4_2_4_force_model_equivalence.toml \\
        [--steps 2000] [--set section.key=value ...]
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile

import numpy as np

RUN = r"""
import sys, numpy as np
import jaxdem
from jaxdem.host.config import load_case
from jaxdem.host.driver import run_batch
from jaxdem.host.io import read_checkpoint
try:
    from jaxdem.host.config import replace
except ImportError:
    from jaxdem.host.spec import replace
case = load_case(sys.argv[1], sys.argv[4:])
steps = int(sys.argv[2])
case = replace(case, {"run.duration": steps * case.resolved.dt, "run.snapshots": 0, "run.progress": False,
                      "run.checkpoint_every": 10 ** 6})
run_batch([case], [sys.argv[3]], progress=False)
state = read_checkpoint(sys.argv[3] + "/checkpoint.h5")[0]
np.savez(sys.argv[3] + "/end.npz", position=np.asarray(state.particles.position),
         radius=np.asarray(state.particles.radius), active=np.asarray(state.particles.active), step=int(state.step))
"""


def end_state(tree, case, steps, sets, out):
    """The end state of ``steps`` steps of the case (insertion included: the driver's loop, into ``out``)."""
    env = dict(os.environ, PYTHONPATH=os.path.abspath(tree))
    os.makedirs(out)
    subprocess.run([sys.executable, "-c", RUN, os.path.abspath(case), str(steps), out, *sets], env=env, check=True,
                   cwd=tempfile.gettempdir())
    return np.load(os.path.join(out, "end.npz"))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--a", required=True)
    ap.add_argument("--b", required=True)
    ap.add_argument("--case", required=True)
    ap.add_argument("--steps", type=int, default=2000)
    ap.add_argument("--set", action="append", default=[])
    args = ap.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        a = end_state(args.a, args.case, args.steps, args.set, os.path.join(tmp, "a"))
        b = end_state(args.b, args.case, args.steps, args.set, os.path.join(tmp, "b"))
    act = a["active"] & b["active"]
    dx = np.abs(a["position"][act] - b["position"][act]).max() if act.any() else 0.0
    out = {"case": args.case, "steps": int(a["step"]), "particles": int(act.sum()),
           "max_dx_over_radius": float(dx / a["radius"].min()),
           "bitwise_equal": bool(np.array_equal(a["position"], b["position"]))}
    print(json.dumps(out))
    return out


if __name__ == "__main__":
    main()
