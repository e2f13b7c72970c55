"""Sweeps over several processes (jax.distributed on 127.0.0.1, gloo CPU collectives): each process
runs its share of the members, process 0 writes sweep.json once all have finished, and every member
ends where it ends in a one-process sweep."""
import json
import os
import socket
import subprocess
import sys

import numpy as np
import pytest

from helpers import R, SMALL_CASE
from jaxdem.host.config import ConfigError
from jaxdem.host.io import read_checkpoint
from jaxdem.host.processes import ProcessGroup, check_processes, share

VARY = "insertion.v_vf=0,0.5,1.0"


def test_process_flags_are_checked_with_what_is_allowed(monkeypatch):
    for name in ("JAXDEM_COORDINATOR", "JAXDEM_NUM_PROCESSES", "JAXDEM_PROCESS_ID"):
        monkeypatch.delenv(name, raising=False)
    assert check_processes() is None
    assert check_processes("127.0.0.1:1234", 2, 1) == ("127.0.0.1:1234", 2, 1)
    with pytest.raises(ConfigError, match="missing: --process-id"):
        check_processes("127.0.0.1:1234", 2, None)
    with pytest.raises(ConfigError, match=r"--coordinator 'localhost' is not allowed: give HOST:PORT"):
        check_processes("localhost", 2, 0)
    with pytest.raises(ConfigError, match=r"--process-id 2 is not allowed: must be 0 to 1"):
        check_processes("127.0.0.1:1234", 2, 2)
    monkeypatch.setenv("JAXDEM_COORDINATOR", "10.0.0.1:999")
    monkeypatch.setenv("JAXDEM_NUM_PROCESSES", "4")
    monkeypatch.setenv("JAXDEM_PROCESS_ID", "three")
    with pytest.raises(ConfigError, match=r"JAXDEM_PROCESS_ID = 'three' is not allowed: must be an integer"):
        check_processes()
    monkeypatch.setenv("JAXDEM_PROCESS_ID", "3")
    assert check_processes() == ("10.0.0.1:999", 4, 3)


def test_shares_cover_every_member_once_in_order():
    items = list(range(7))
    for p in (1, 2, 3, 7, 9):
        parts = [share(items, ProcessGroup(k, p)) for k in range(p)]
        assert sum(parts, []) == items
        assert max(map(len, parts)) - min(map(len, parts)) <= 1


def _free_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.mark.slow
def test_a_sweep_over_two_processes_equals_the_one_process_sweep(tmp_path):
    case = tmp_path / "case.toml"
    case.write_text(SMALL_CASE)
    env = dict(os.environ, JAX_PLATFORMS="cpu")
    jaxdem = [sys.executable, "-m", "jaxdem.host.cli", "sweep", str(case), "--vary", VARY, "--no-figures"]
    # the reference runs its members one by one: its one program (a batch of 1) is then process 1's, loaded
    # from the compile cache, and process 0's batch of 2 is checked against members run alone
    one = subprocess.run(jaxdem + ["--out", str(tmp_path / "one"), "--no-batch"], env=env, capture_output=True,
                         text=True, timeout=900)
    assert one.returncode == 0, one.stderr[-3000:]
    port = _free_port()
    procs = [subprocess.Popen(jaxdem + ["--out", str(tmp_path / "two"), "--coordinator", f"127.0.0.1:{port}",
                                        "--num-processes", "2", "--process-id", str(k)],
                              env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
             for k in range(2)]
    outs = [p.communicate(timeout=900) for p in procs]
    for p, (_, err) in zip(procs, outs):
        assert p.returncode == 0, err[-3000:]
    assert "sweep.json" in outs[0][0] and "sweep.json" not in outs[1][0]  # written once, by process 0
    recs = {r["member"]: r for r in json.load(open(tmp_path / "two" / "sweep.json"))}
    ref = {r["member"]: r for r in json.load(open(tmp_path / "one" / "sweep.json"))}
    assert sorted(recs) == sorted(ref) and len(recs) == 3
    assert sorted(r["ensemble_size"] for r in recs.values()) == [1, 2, 2]  # 3 members: shares of 2 and 1
    assert all(r["ensemble_size"] == 1 for r in ref.values())
    for m in ref:
        a = read_checkpoint(os.path.join(ref[m]["dir"], "checkpoint.h5"))[0]
        b = read_checkpoint(os.path.join(recs[m]["dir"], "checkpoint.h5"))[0]
        assert int(a.step) == int(b.step) > 0 and int(a.contacts) == int(b.contacts)
        # a member run alone against the same member in a batch of 2 or 1: the same physics
        # (vectorised sums may differ in the last bits)
        dx = np.abs(np.asarray(a.particles.position) - np.asarray(b.particles.position)).max()
        assert dx <= 1e-9 * R
        assert recs[m]["summary"]["bed_particles"] == ref[m]["summary"]["bed_particles"]
