"""Stream-insertion runs end to end: mass flow, reproducibility, analysis, XDMF, CLI, vmapped sweeps."""
import json
import os
import xml.etree.ElementTree as ET

import h5py
import jax
import numpy as np
import pytest

from jaxdem.host.cli import main
from jaxdem.host.config import load_case, particle_mass_of, stream_interval_of
from jaxdem.host.io import load_run, read_checkpoint
from jaxdem.host.runner import run_case

STREAM = """
[run]
name = "stream"
duration = 3.6e-4
chunk_steps = 100
snapshots = 4
checkpoint_every = 1000
progress = false
[material]
surface_energy = 0.004
[particles]
count = 120
[domain]
lx = 24e-6
ly = 24e-6
lz = 120e-6
[insertion]
kind = "stream"
factory_height = 30e-6
mass_flow_rate = 2.3e-8
interval = 9.3e-6
v_ad = 0.5
v_vf = 0.5
"""


@pytest.fixture(scope="module")
def stream_run(tmp_path_factory):
    out = str(tmp_path_factory.mktemp("stream") / "a")
    case = load_case(STREAM, is_text=True)
    return case, out, run_case(case, out)


def test_stream_mass_flow_rate_is_kept_over_time(stream_run):
    case, out, summary = stream_run
    ts = load_run(out).timeseries
    m = particle_mass_of(case)
    interval, k_chunks = stream_interval_of(case)
    mdot = case["insertion"]["mass_flow_rate"]
    t, n = ts["time"][1:], ts["n_active"][1:]  # rows after each chunk (the first is before any batch)
    batch_start = np.floor(t / interval - 1e-6) * interval
    filling = n < case["particles"]["count"]
    assert filling.sum() > 20
    mass = n[filling] * m
    assert np.all(np.abs(mass - mdot * (batch_start[filling] + interval)) <= m * (1 + 1e-9))
    rate = np.polyfit(batch_start[filling], mass, 1)[0]
    assert rate == pytest.approx(mdot, rel=0.02)
    assert summary["particles"] == case["particles"]["count"]


def test_a_streams_snapshots_place_only_the_inserted_particles(stream_run):
    """A slot not yet inserted has a NaN position in run.h5 (viewers skip it), every inserted one a finite one."""
    case, out, _ = stream_run
    run = load_run(out)
    partly = [run.snapshot(k) for k in range(len(run.snapshot_names))]
    partly = [s for s in partly if 0 < s["active"].sum() < case["particles"]["count"]]
    assert partly, "no snapshot while the stream was filling"
    for s in partly:
        assert np.isfinite(s["position"][s["active"]]).all() and np.isnan(s["position"][~s["active"]]).all()


def test_the_same_seed_gives_the_same_run(stream_run, tmp_path):
    case, out, _ = stream_run
    run_case(case, str(tmp_path / "b"), make_figures=False)
    a, _ = read_checkpoint(os.path.join(out, "checkpoint.h5"))
    b, _ = read_checkpoint(str(tmp_path / "b" / "checkpoint.h5"))
    for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b)):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))


def test_analysis_of_a_saved_run_and_its_files(stream_run, capsys):
    case, out, summary = stream_run
    assert main(["analyze", out]) == 0
    printed = capsys.readouterr().out
    a = json.load(open(os.path.join(out, "analysis.json")))
    assert a["bed_particles"] + a["falling_particles"] == a["particles_active"] == 120
    assert a["bed_particles"] > 40 and a["falling_particles"] > 10 and 0.05 < a["bed_packing_fraction"] < 0.64
    assert a["bed_height_m"] == pytest.approx(summary["bed_height_m"])
    hist = np.asarray(a["bed_coordination_histogram"])  # 0..12: its mean is the bed's mean coordination
    assert np.dot(np.arange(len(hist)), hist) == pytest.approx(a["bed_mean_coordination"], rel=1e-12)
    lx, ly, slab = case["domain"]["lx"], case["domain"]["ly"], 4 * case["particles"]["radius"]
    v_bed = a["bed_particles"] * 4 / 3 * np.pi * case["particles"]["radius"] ** 3
    assert np.sum(a["profile_phi"]) * lx * ly * slab == pytest.approx(v_bed, rel=1e-9)  # all bed volume, once
    assert a["bed_height_m"] * lx * ly * 0.64 > v_bed  # the bed's solid fits below its height
    assert a["bed_height_series_m"][-1] > a["bed_height_series_m"][1]
    assert '"bed_packing_fraction"' in printed
    for f in ("profile.png", "coordination.png", "bed_height.png", "snapshot.png", "timeseries.png"):
        assert os.path.getsize(os.path.join(out, f)) > 1000
    # run.xdmf points at datasets that exist, with the right sizes
    root = ET.parse(os.path.join(out, "run.xdmf")).getroot()
    items = root.findall(".//DataItem")
    assert len(items) >= 4 * 8
    with h5py.File(os.path.join(out, "run.h5")) as f:
        for it in items:
            path = it.text.split(":", 1)[1]
            dims = tuple(int(v) for v in it.attrib["Dimensions"].split())
            assert f[path].shape == dims


def test_a_sweep_runs_as_a_vmapped_ensemble_equal_to_solo_runs(stream_run, tmp_path):
    case, out, _ = stream_run
    path = tmp_path / "c.toml"
    path.write_text(STREAM.replace("duration = 3.6e-4", "duration = 9.3e-5"))
    assert main(["sweep", str(path), "--vary", "material.surface_energy=0.004,0.0004", "--out",
                 str(tmp_path / "sw")]) == 0
    recs = json.load(open(tmp_path / "sw" / "sweep.json"))
    assert [r["ensemble_size"] for r in recs] == [2, 2]
    assert os.path.exists(tmp_path / "sw" / "sweep.png")
    solo = load_case(str(path), ["material.surface_energy=0.0004"])
    run_case(solo, str(tmp_path / "solo"), make_figures=False)
    a, _ = read_checkpoint(str(tmp_path / "solo" / "checkpoint.h5"))
    b, _ = read_checkpoint(os.path.join(recs[1]["dir"], "checkpoint.h5"))
    pa, pb = a.particles, b.particles
    np.testing.assert_array_equal(np.asarray(pa.active), np.asarray(pb.active))
    act = np.asarray(pa.active)
    assert act.sum() > 30
    np.testing.assert_allclose(np.asarray(pb.position)[act], np.asarray(pa.position)[act], rtol=0, atol=1e-12)
    np.testing.assert_allclose(np.asarray(pb.velocity)[act], np.asarray(pa.velocity)[act], rtol=1e-8, atol=1e-12)



def test_a_sweep_resumes_bit_for_bit(tmp_path, capsys):
    """One host loop for run, sweep and resume: a sweep stopped half-way (a shorter duration) and
    continued with --resume equals the sweep run in one go, member by member, bit for bit; resuming
    a finished sweep keeps it as it is."""
    path = tmp_path / "c.toml"
    path.write_text(STREAM.replace("duration = 3.6e-4", "duration = 9.3e-5"))
    vary = ["--vary", "material.surface_energy=0.004,0.0004"]
    assert main(["sweep", str(path), *vary, "--out", str(tmp_path / "whole"), "--set", "run.snapshots=0"]) == 0
    split = ["sweep", str(path), *vary, "--out", str(tmp_path / "split"), "--set", "run.snapshots=0"]
    assert main(split + ["--set", "run.duration=4.65e-5"]) == 0
    half = json.load(open(tmp_path / "split" / "sweep.json"))
    assert main(split) == 2  # refused without --resume
    assert "--resume" in capsys.readouterr().err
    assert main(split + ["--resume"]) == 0
    whole = json.load(open(tmp_path / "whole" / "sweep.json"))
    done = json.load(open(tmp_path / "split" / "sweep.json"))
    assert [r["member"] for r in whole] == [r["member"] for r in done] and len(whole) == 2
    for w, s, h in zip(whole, done, half):
        a, _ = read_checkpoint(os.path.join(w["dir"], "checkpoint.h5"))
        b, attrs = read_checkpoint(os.path.join(s["dir"], "checkpoint.h5"))
        assert int(a.step) == int(b.step) == w["summary"]["steps"] == s["summary"]["steps"] > h["summary"]["steps"]
        assert "duration = 9.3e-05" in attrs["case"]
        for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b)):
            np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
    before = {r["dir"]: os.path.getmtime(os.path.join(r["dir"], "checkpoint.h5")) for r in done}
    assert main(split + ["--resume"]) == 0
    assert before == {r["dir"]: os.path.getmtime(os.path.join(r["dir"], "checkpoint.h5")) for r in done}


def test_one_particle_on_top_barely_moves_the_robust_bed_measure(stream_run):
    """A particle laid on the highest bed particle of a settled pour (a small bed: ~50 particles)
    changes the robust bed height and packing fraction by about its share of the bed's volume
    (< 3 / N_bed), the paper's highest-particle height by a diameter and its average by more."""
    from jaxdem.analysis.run_analysis import snapshot_bed
    case, out, _ = stream_run
    snap = load_run(out).snapshot(-1)
    before = snapshot_bed(snap, case)
    x = before["position"][before["mask"]]
    top = x[np.argmax(x[:, 2])]
    r = float(snap["radius"][0])
    extra = {k: np.concatenate([v, v[:1]]) for k, v in snap.items() if isinstance(v, np.ndarray) and v.ndim}
    extra["position"][-1] = top + np.array([0.0, 0.0, 2 * r * 1.001])
    extra["active"][-1] = True
    after = snapshot_bed(extra, case)
    n_bed = int(before["mask"].sum())
    assert after["mask"].sum() == n_bed + 1  # it touches the bed, so it is bed
    assert abs(after["robust_height"] / before["robust_height"] - 1) < 3 / n_bed
    assert abs(after["robust_average"] / before["robust_average"] - 1) < 3 / n_bed
    assert after["height"] - before["height"] == pytest.approx(2 * r * 1.001, rel=1e-6)
    assert after["height"] / before["height"] - 1 > 3 / n_bed
