"""Sweeps over devices: a batch's member axis spread over several (forced CPU) devices.

The multi-device run happens in a subprocess with --xla_force_host_platform_device_count, set
before JAX starts. Each member must end where it ends when the batch runs on one device (the same contacts, positions
to 1e-9 of the radius), also when the members do not divide the devices (3 on 2: padded to 4).
"""
import json
import os
import subprocess
import sys
import textwrap

import pytest

from helpers import R, SMALL_CASE
from jaxdem.host.cli import main

SCRIPT = textwrap.dedent('''
    import json, os, sys
    import jax, numpy as np
    from jaxdem.host.config import load_case
    from jaxdem.host.driver import run_batch
    from jaxdem.host.io import read_checkpoint
    from jaxdem.host.config import replace
    case_text, out = sys.argv[1], sys.argv[2]
    base = load_case(case_text, is_text=True)
    cases = [replace(base, {"insertion.v_vf": v, "run.name": f"v{v}"}) for v in (0.0, 0.5, 1.0)]
    ends = {}
    for devices in (1, 2):
        dirs = [os.path.join(out, f"d{devices}", c["run"]["name"]) for c in cases]
        summaries = run_batch(cases, dirs, progress=False, devices=devices)
        ends[devices] = [read_checkpoint(os.path.join(d, "checkpoint.h5"))[0] for d in dirs]
        assert all(s["devices"] == devices for s in summaries), [s["devices"] for s in summaries]
    same_contacts = all(int(a.contacts) == int(b.contacts) and int(a.wall_contacts) == int(b.wall_contacts)
                        and np.array_equal(np.asarray(a.particles.active), np.asarray(b.particles.active))
                        for a, b in zip(ends[1], ends[2]))
    moved = [float(np.abs(np.asarray(a.particles.position) - np.asarray(b.particles.position)).max())
             for a, b in zip(ends[1], ends[2])]
    differ = not np.array_equal(np.asarray(ends[2][0].particles.position), np.asarray(ends[2][1].particles.position))
    print(json.dumps({"devices": len(jax.local_devices()), "same_contacts": same_contacts, "max_dx": max(moved),
                      "members_differ": differ, "steps": int(ends[2][0].step)}))
''')


@pytest.mark.slow
def test_members_spread_over_two_devices_equal_the_one_device_batch(tmp_path):
    env = dict(os.environ, XLA_FLAGS="--xla_force_host_platform_device_count=2", JAX_PLATFORMS="cpu")
    out = subprocess.run([sys.executable, "-c", SCRIPT, SMALL_CASE, str(tmp_path)], env=env, capture_output=True,
                         text=True, timeout=900, cwd=os.path.dirname(__file__))
    assert out.returncode == 0, out.stderr[-3000:]
    r = json.loads(out.stdout.strip().splitlines()[-1])
    assert r["devices"] == 2 and r["steps"] > 0
    assert r["members_differ"]  # the members are different runs (v_vf 0 and 0.5)
    assert r["same_contacts"]
    # the same physics: positions equal to 1e-9 of the radius (the padded batch of 4 vectorises
    # differently from the batch of 3, so the last bits of the sums may differ: measured 1.4e-20 m)
    assert r["max_dx"] <= 1e-9 * R


def test_devices_beyond_the_local_ones_are_refused_before_any_work(tmp_path, capsys):
    import jax
    case = tmp_path / "case.toml"
    case.write_text(SMALL_CASE)
    n = len(jax.local_devices())
    rc = main(["sweep", str(case), "--vary", "insertion.v_vf=0,0.5", "--out", str(tmp_path / "sw"),
               "--devices", str(n + 1)])
    err = capsys.readouterr().err
    assert rc == 2 and f"--devices {n + 1}" in err and f"give 1 to {n}" in err
    assert not (tmp_path / "sw").exists()
