"""Data safety and clean errors: one row per fault, each with its exit code, the key or file its
message names, no traceback, and an output directory left as it was by a refused command."""
import hashlib
import json
import os
import shutil
import signal
import subprocess
import sys
import time

import h5py
import jax
import numpy as np
import pytest

from jaxdem.host.cli import main
from jaxdem.host.io import read_checkpoint
from jaxdem.host.run_dir import RUN_FIGURES, RUN_FILES, RunDirectoryError, clear_sweep, prepare_run_dir

from helpers import SMALL_CASE as SMALL

SWEEP = SMALL + '[sweep]\nvary = ["material.friction=0.3,0.5"]\n'


def cli(capsys, *args):
    """(exit code, stdout, stderr) of ``jaxdem ARGS`` run in this process."""
    rc = main([str(a) for a in args])
    out, err = capsys.readouterr()
    return rc, out, err


def state_of(path):
    """{relative path: sha256} of every file under path (None if path does not exist)."""
    if not os.path.exists(path):
        return None
    files = {}
    for root, _, names in os.walk(path):
        for n in names:
            f = os.path.join(root, n)
            files[os.path.relpath(f, path)] = hashlib.sha256(open(f, "rb").read()).hexdigest()
    return files


def assert_clean_error(rc, err, code, words):
    assert rc == code, err
    assert "Traceback" not in err
    line = err.strip().splitlines()[-1]
    assert line.startswith("error:") and len(err.strip().splitlines()) == 1, err
    for w in words:
        assert w in line, (w, line)


on_base_run = pytest.mark.xdist_group("base_run")  # one worker makes the run for the tests that copy it


@pytest.fixture(scope="module")
def base_run(tmp_path_factory):
    """A finished small run made by `jaxdem run` (figures included): (case path, run dir)."""
    root = tmp_path_factory.mktemp("base")
    path = root / "small.toml"
    path.write_text(SMALL)
    assert main(["run", str(path), "--out", str(root / "run"), "--no-progress"]) == 0
    return path, root / "run"


def copy_run(base_run, tmp_path):
    d = tmp_path / "run"
    shutil.copytree(base_run[1], d)
    return d


# -- bad values: run, info and sweep refuse them before anything is written -----------------------------
BAD_SETS = [
    ("material.youngs_modulus=inf", ["[material] youngs_modulus", "inf", "finite"]),
    ("run.duration=inf", ["[run] duration", "inf", "finite"]),
    ("material.friction=nan", ["[material] friction", "nan", "finite"]),
    ("run.dt=inf", ["[run] dt", "inf", "finite"]),
    ("domain.gravity=[0.0, 0.0, true]", ["[domain] gravity", "True", "3 finite numbers"]),
    ("domain.gravity=[0.0, 0.0, inf]", ["[domain] gravity", "inf", "3 finite numbers"]),
    ("run.seed=-1", ["[run] seed", "-1", ">= 0"]),
    ("run.seed=1.5", ["[run] seed", "1.5", "integer"]),
    ("insertion.z_max=-1", ["[insertion] z_max", "-1", '"top"']),
    ("insertion.factory_height=-1", ["[insertion] factory_height", "-1", '"auto"']),
    ("analysis.falling_z_min=-1", ["[analysis] falling_z_min", "-1", '"auto"']),
    ("particles.a=1e-6", ["[particles] a", "does not apply", "sphere"]),
]


@pytest.mark.parametrize("command", ["run", "info", "sweep"])
@pytest.mark.parametrize("override, words", BAD_SETS, ids=[b[0] for b in BAD_SETS])
def test_bad_values_are_refused_by_every_command(tmp_path, capsys, command, override, words):
    path = tmp_path / "c.toml"
    path.write_text(SWEEP)
    out = tmp_path / "out"
    args = [command, path, "--set", override] + (["--out", out] if command != "info" else [])
    rc, _, err = cli(capsys, *args)
    assert_clean_error(rc, err, 2, words)
    assert not out.exists()


@pytest.mark.parametrize("text, words", [
    ("[material]\nyoungs_modulus = inf\n", ["youngs_modulus", "inf"]),
    ("[material]\nrestitution = nan\n", ["restitution", "nan"]),
    ("[run]\nduration = inf\n", ["duration", "inf"]),
    ("[particles]\nshape = \"superquadric\"\nradius = 1.8e-6\n", ["[particles] radius", "does not apply"]),
])
def test_non_finite_and_misplaced_keys_in_the_file(tmp_path, capsys, text, words):
    base = SMALL.replace("duration = 2.0e-5\n", "") if "duration" in text else SMALL
    sections = {}
    for block in text.strip().split("\n["):  # merge the row's keys into the base case's sections
        head, *body = block.strip("[").split("\n")
        sections[head.strip("]")] = body
    merged = base
    for head, body in sections.items():
        merged = merged.replace(f"[{head}]\n", f"[{head}]\n" + "\n".join(body) + "\n", 1)
    path = tmp_path / "c.toml"
    path.write_text(merged)
    rc, _, err = cli(capsys, "info", path)
    assert_clean_error(rc, err, 2, words)


def test_binary_case_file_is_a_clean_error(tmp_path, capsys):
    path = tmp_path / "c.toml"
    path.write_bytes(b"\x89HDF\r\n\x1a\n\xff\xfe\x00\x01")
    for args in (["info", path], ["run", path, "--out", tmp_path / "o"], ["sweep", path, "--out", tmp_path / "o"]):
        rc, _, err = cli(capsys, *args)
        assert_clean_error(rc, err, 2, [str(path), "UTF-8"])
    assert not (tmp_path / "o").exists()


def test_nan_is_never_written_back_as_another_value():
    from jaxdem.host.config import _toml_value
    with pytest.raises(ValueError, match="NaN"):
        _toml_value(float("nan"))
    assert _toml_value(float("inf")) == "inf" and _toml_value(-2.5) == "-2.5"


def test_word_defaults_resolve_as_before(tmp_path):
    from jaxdem.host.config import factory_of, insertion_top_of, load_case, stored_case, to_toml
    c = load_case(SMALL, is_text=True)
    assert c["insertion"]["z_max"] == "top" and insertion_top_of(c) == 60e-6
    s = load_case(SMALL + "kind = \"stream\"\nmass_flow_rate = 1e-10\n", is_text=True)
    lo, hi = factory_of(s)
    assert hi == pytest.approx(60e-6) and hi - lo == pytest.approx(min(267 * 2 * 1.82e-6, 60e-6))
    # a case stored by an earlier version (-1 markers, every particle key) reads as the same case
    old = to_toml(c).replace('z_max = "top"', "z_max = -1.0").replace("[particles]\n", "[particles]\na = 1.5e-06\n")
    assert stored_case(old) == c


# -- run directories -------------------------------------------------------------------------------------
@on_base_run
@pytest.mark.slow
def test_existing_run_is_refused_and_left_unchanged(base_run, tmp_path, capsys):
    path, _ = base_run
    d = copy_run(base_run, tmp_path)
    before = state_of(d)
    for command in ("run", "sweep"):
        rc, _, err = cli(capsys, command, path, "--out", d, *(["--vary", "material.friction=0.3"]
                                                               if command == "sweep" else []))
        assert_clean_error(rc, err, 2, [str(d), "--force"] + (["--resume"] if command == "run" else []))
        assert state_of(d) == before


def test_out_that_is_a_file_or_cannot_be_made(tmp_path, capsys):
    path = tmp_path / "c.toml"
    path.write_text(SMALL)
    f = tmp_path / "a_file"
    f.write_text("keep me")
    for out, words in ((f, ["is an existing file"]), (f / "sub", ["cannot be created"])):
        rc, _, err = cli(capsys, "run", path, "--out", out, "--no-progress")
        assert_clean_error(rc, err, 2, [str(out)] + words)
    assert f.read_text() == "keep me"


@on_base_run
@pytest.mark.slow
def test_force_clears_the_old_run_and_only_its_files(base_run, tmp_path, capsys):
    path, _ = base_run
    d = copy_run(base_run, tmp_path)
    (d / "checkpoint_failure.h5").write_text("stale")  # the old run's files, some not made again
    (d / "clusters.png").write_text("stale")
    (d / "notes.txt").write_text("mine")
    rc, _, err = cli(capsys, "run", path, "--out", d, "--force", "--no-progress", "--set", "run.snapshots=0",
                     "--set", 'run.name="replacement"')
    assert rc == 0, err
    assert not (d / "checkpoint_failure.h5").exists() and not (d / "clusters.png").exists()
    assert (d / "notes.txt").read_text() == "mine"
    with h5py.File(d / "run.h5") as f:
        assert 'name = "replacement"' in f.attrs["case"] and len(f["snapshots"]) == 0
    assert json.load(open(d / "summary.json"))["name"] == "replacement"
    assert not (d / "run.xdmf").exists() and not (d / "snapshot.png").exists()  # no snapshot: no figures of one


def test_clear_sweep_removes_member_runs_only(tmp_path):
    (tmp_path / "m1").mkdir()
    (tmp_path / "m1" / "run.h5").write_text("x")
    (tmp_path / "m2").mkdir()
    (tmp_path / "m2" / "summary.json").write_text("{}")
    (tmp_path / "m2" / "mine.txt").write_text("keep")
    (tmp_path / "other").mkdir()
    (tmp_path / "other" / "run.h5").write_text("not a member")
    (tmp_path / "sweep.json").write_text(json.dumps([{"member": "m1"}, {"member": "m2"}]))
    (tmp_path / "sweep.png").write_text("x")
    clear_sweep(str(tmp_path))
    assert sorted(os.listdir(tmp_path)) == ["m2", "other"]
    assert os.listdir(tmp_path / "m2") == ["mine.txt"] and (tmp_path / "other" / "run.h5").exists()
    assert "run.h5" in RUN_FILES


@on_base_run
@pytest.mark.slow
def test_demo_replaces_only_its_own_runs(base_run, tmp_path):
    from jaxdem.host.cli import _demo_out_ok
    d = copy_run(base_run, tmp_path)
    with pytest.raises(RunDirectoryError, match="not the demo's"):
        _demo_out_ok(str(d))
    with h5py.File(d / "checkpoint.h5", "a") as f:
        f.attrs["case"] = f.attrs["case"].replace('name = "small"', 'name = "demo_stream_cubes"')
    _demo_out_ok(str(d))  # an earlier demo run: replaced
    prepare_run_dir(str(d), force=True)
    assert not any(os.path.exists(d / n) for n in RUN_FILES)


# -- resume ----------------------------------------------------------------------------------------------
@on_base_run
@pytest.mark.parametrize("sets, words", [
    (["material.surface_energy=0.001"], ["[material] surface_energy = 0.004 there, 0.001 now", "longer"]),
    (["run.duration=1e-5"], ["[run] duration = 2e-05 there, 1e-05 now", "only make it longer"]),
    (["particles.count=31", "run.duration=4e-5"], ["[particles] count = 30 there, 31 now"]),  # longer: not named
])
@pytest.mark.slow
def test_resume_with_another_case_is_refused(base_run, tmp_path, capsys, sets, words):
    path, _ = base_run
    d = copy_run(base_run, tmp_path)
    before = state_of(d)
    args = ["run", path, "--out", d, "--resume", "--no-progress"]
    for s in sets:
        args += ["--set", s]
    rc, _, err = cli(capsys, *args)
    assert_clean_error(rc, err, 2, words)
    if "run.duration=4e-5" in sets:
        assert "[run] duration =" not in err  # not listed: a longer duration is the change a resume may make
    assert state_of(d) == before


@on_base_run
@pytest.mark.slow
def test_resume_to_a_longer_duration_stores_one_case_everywhere(base_run, tmp_path, capsys):
    """The longer case stored in every file; resumed with --no-figures, the run leaves none of the figures (nor
    run.xdmf) of its part before the resume: they would show an earlier state."""
    path, _ = base_run
    d = copy_run(base_run, tmp_path)
    assert (d / "profile.png").is_file() and (d / "run.xdmf").is_file()
    rc, _, err = cli(capsys, "run", path, "--out", d, "--resume", "--no-progress", "--set", "run.duration=3e-5",
                     "--no-figures")
    assert rc == 0, err
    assert not any((d / name).exists() for name in RUN_FIGURES + ("run.xdmf",))
    state, attrs = read_checkpoint(str(d / "checkpoint.h5"))
    with h5py.File(d / "run.h5") as f:
        stored = f.attrs["case"]
        steps = f["timeseries"]["step"][()]
    assert "duration = 3e-05" in stored and "duration = 3e-05" in attrs["case"]
    summary = json.load(open(d / "summary.json"))
    assert summary["steps"] == int(state.step) == int(steps[-1]) and summary["time_s"] >= 3e-5
    assert np.all(np.diff(steps) > 0)  # one row per chunk, none repeated
    assert "figures" not in summary


@on_base_run
@pytest.mark.parametrize("target", ["checkpoint.h5", "run.h5"])
@pytest.mark.parametrize("damage", ["truncated", "foreign"])
@pytest.mark.slow
def test_damaged_run_files_are_clean_errors(base_run, tmp_path, capsys, target, damage):
    path, _ = base_run
    d = copy_run(base_run, tmp_path)
    f = d / target
    if damage == "truncated":
        f.write_bytes(f.read_bytes()[:2000])
    else:
        f.unlink()
        with h5py.File(f, "w") as h:
            h.create_dataset("x", data=np.arange(3))
    before = state_of(d)
    commands = [["run", path, "--out", d, "--resume", "--no-progress"]] if target == "checkpoint.h5" else \
        [["analyze", d], ["plot", d]]
    for args in commands:
        rc, _, err = cli(capsys, *args)
        assert_clean_error(rc, err, 2, [str(f)])
        assert state_of(d) == before


def test_debug_shows_the_traceback(tmp_path):
    path = tmp_path / "c.toml"
    path.write_text(SMALL)
    from jaxdem.host.config import ConfigError
    with pytest.raises(ConfigError, match="youngs_modulus"):
        main(["--debug", "info", str(path), "--set", "material.youngs_modulus=inf"])


def _jaxdem(*args, **kw):
    env = dict(os.environ, JAX_PLATFORMS="cpu")
    return subprocess.Popen([sys.executable, "-m", "jaxdem.host.cli", *map(str, args)], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, env=env, **kw)


@pytest.mark.slow
def test_ctrl_c_writes_a_checkpoint_that_resumes_bit_for_bit(tmp_path):
    from jaxdem.host.config import load_case
    from jaxdem.host.runner import run_case
    from jaxdem.host.initial_state import steps_of
    text = SMALL.replace("duration = 2.0e-5", "duration = 1.0e-4").replace("chunk_steps = 100", "chunk_steps = 20") \
        .replace("checkpoint_every = 2", "checkpoint_every = 5") + "[neighbors]\ncapacity_factor = 4.0\n"  # 1 regrowth
    path = tmp_path / "c.toml"
    path.write_text(text)
    d = tmp_path / "run"
    proc = _jaxdem("run", path, "--out", d, "--no-progress")
    deadline = time.time() + 300  # the first regular checkpoint (chunk 5) says the chunks are running
    while time.time() < deadline and proc.poll() is None and not (d / "checkpoint.h5").exists():
        time.sleep(0.02)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=300)
    assert proc.returncode == 130, err
    assert "Traceback" not in err and "--resume" in err and str(d) in err
    cut, _ = read_checkpoint(str(d / "checkpoint.h5"))
    case = load_case(text, is_text=True)
    n_chunks, chunk = steps_of(case)
    assert 5 * chunk <= int(cut.step) < n_chunks * chunk  # stopped inside the run, at a chunk boundary
    assert int(cut.step) % chunk == 0
    resumed = _jaxdem("run", path, "--out", d, "--no-progress", "--resume", "--no-figures")
    _, err = resumed.communicate(timeout=600)
    assert resumed.returncode == 0, err
    a, _ = read_checkpoint(str(d / "checkpoint.h5"))
    run_case(case, str(tmp_path / "whole"), make_figures=False)
    b, _ = read_checkpoint(str(tmp_path / "whole" / "checkpoint.h5"))
    assert int(a.step) == int(b.step) > int(cut.step)
    for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b)):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))


# -- calibration -----------------------------------------------------------------------------------------
def _strict_json(text):
    def no_constant(name):
        raise ValueError(f"non-standard JSON constant {name}")
    return json.loads(text, parse_constant=no_constant)


def test_calibration_gamma_zero_and_large_overlaps(capsys):
    from calibration.cli import main as calibrate
    assert calibrate(["equivalent", "--gamma", "0", "0.004", "--json"]) == 0
    out, err = capsys.readouterr()
    rows = _strict_json(out)
    assert rows[0]["gamma_equivalent"] == 0.0 and rows[0]["ratio"] is None and "undefined" in rows[0]["note"]
    assert rows[1]["ratio"] == pytest.approx(2.62, abs=0.01) and rows[1]["note"] is None
    assert "warning" not in err
    assert calibrate(["equivalent", "--gamma", "0"]) == 0
    out, _ = capsys.readouterr()
    assert out.splitlines()[2].split()[2] == "-" and "ratio is undefined" in out
    # gamma = 1 J/m^2: the equilibrium overlap is ~1.6 r, far outside the small-overlap theory
    assert calibrate(["equivalent", "--gamma", "1.0"]) == 0
    _, err = capsys.readouterr()
    assert "small-overlap contact theory" in err and "> 0.1 r" in err


# -- sweeps resume only themselves -----------------------------------------------------------------------
def _sweep_case(tmp_path):
    path = tmp_path / "c.toml"
    path.write_text(SMALL)
    return path


@on_base_run
@pytest.mark.slow
def test_sweep_resume_with_other_members_is_refused_and_changes_nothing(base_run, tmp_path, capsys):
    path = _sweep_case(tmp_path)
    d = tmp_path / "sweep"
    for member in ("surface_energy=0.001", "surface_energy=0.002"):  # a sweep killed in its first batch
        shutil.copytree(base_run[1], d / member)
    before = state_of(d)
    rc, _, err = cli(capsys, "sweep", path, "--out", d, "--vary", "material.surface_energy=0.001,0.003", "--resume")
    assert_clean_error(rc, err, 2, ["--resume", "surface_energy=0.002"])
    assert state_of(d) == before


def test_sweep_plan_is_compared_on_resume(tmp_path, capsys):
    from jaxdem.host.sweep import plan, write_plan
    path = _sweep_case(tmp_path)
    d = tmp_path / "sweep"
    d.mkdir()
    write_plan(str(d), plan(str(path), ["material.surface_energy=0.001,0.002"])[0])
    before = state_of(d)
    for args, words in (
            (["--vary", "material.surface_energy=0.001,0.003"], ["surface_energy=0.003", "surface_energy=0.002"]),
            (["--vary", "material.surface_energy=0.001,0.002", "--set", "material.friction=0.3"],
             ["[material] friction = 0.5 there, 0.3 now"]),
            (["--vary", "material.surface_energy=0.001,0.002", "--set", "run.duration=1e-5"],
             ["[run] duration", "only make it longer"])):
        rc, _, err = cli(capsys, "sweep", path, "--out", d, "--resume", *args)
        assert_clean_error(rc, err, 2, words)
        assert state_of(d) == before


def test_duplicate_sweep_members_are_refused(tmp_path, capsys):
    path = _sweep_case(tmp_path)
    out = tmp_path / "sweep"
    rc, _, err = cli(capsys, "sweep", path, "--out", out, "--vary", "material.density=1000,1000")
    assert_clean_error(rc, err, 2, ["material.density", "1000", "twice"])
    rc, _, err = cli(capsys, "sweep", path, "--out", out, "--zip", "--vary", "material.density=1000,1000",
                     "--vary", "material.friction=0.3,0.3")
    assert_clean_error(rc, err, 2, ["twice"])
    assert not out.exists()


# -- one writer per directory ------------------------------------------------------------------------------
HOLD = "import sys, time\nfrom jaxdem.host.run_dir import writing\nwith writing(sys.argv[1]):\n" \
       "    print('held', flush=True)\n    time.sleep(600)\n"


@on_base_run
@pytest.mark.slow
def test_a_second_writer_is_refused_and_a_killed_holder_releases(base_run, tmp_path, capsys):
    path, _ = base_run
    d = copy_run(base_run, tmp_path)
    holder = subprocess.Popen([sys.executable, "-c", HOLD, str(d)], stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "held"
        before = state_of(d)
        for args in (["run", path, "--out", d, "--resume", "--no-progress"], ["run", path, "--out", d, "--force"],
                     ["sweep", path, "--out", d, "--vary", "material.friction=0.3,0.4", "--force"], ["analyze", d]):
            rc, _, err = cli(capsys, *args)
            assert_clean_error(rc, err, 2, [str(d), "in use", f"pid {holder.pid}"])
            assert state_of(d) == before
    finally:
        holder.kill()
        holder.wait()
    assert (d / ".jaxdem.lock").exists()  # left by the killed holder: stale, taken over
    rc, _, err = cli(capsys, "analyze", d)
    assert rc == 0, err
    assert not (d / ".jaxdem.lock").exists()


# -- every run ends: bounded before it starts --------------------------------------------------------------
@pytest.mark.parametrize("override, words", [
    ("run.duration=1e300", ["[run] duration", "max_steps"]),
    ("material.youngs_modulus=1e300", ["youngs_modulus = 1e+300", "max_steps"]),
    ("run.chunk_steps=9223372036854775807", ["[run] chunk_steps", "[1, 1000000]"]),
    ("particles.count=2000", ["[particles] count = 2000", "at most"]),
    ("run.snapshots=5000", ["[run] snapshots = 5000", "at most 5"]),
])
def test_runs_that_cannot_end_or_start_are_refused(tmp_path, capsys, override, words):
    path = _sweep_case(tmp_path)
    out = tmp_path / "out"
    for command in ("info", "run"):
        rc, _, err = cli(capsys, command, path, "--set", override, *(["--out", out] if command == "run" else []))
        assert_clean_error(rc, err, 2, words)
    assert not out.exists()


def test_memory_above_the_limit_is_refused_by_run_and_named_by_info(tmp_path, capsys):
    path = _sweep_case(tmp_path)
    out = tmp_path / "out"
    rc, _, err = cli(capsys, "run", path, "--out", out, "--set", "run.max_memory_gb=1e-6")
    assert_clean_error(rc, err, 2, ["[run] max_memory_gb = 1e-06", "GB"])
    assert not out.exists()
    rc, _, err = cli(capsys, "info", path, "--set", "run.max_memory_gb=1e-6")
    assert rc == 0 and "warning:" in err and "max_memory_gb" in err
    # a long run: warned of, not refused
    rc, _, err = cli(capsys, "info", path, "--set", "run.duration=30.0", "--set", "run.chunk_steps=1000000")
    assert rc == 0 and "warning:" in err and "days on 2 CPU cores" in err


def test_info_never_raises_on_a_valid_case(tmp_path, capsys):
    path = _sweep_case(tmp_path)
    rc, out, err = cli(capsys, "info", path, "--set", "material.density=1e300", "--set", "run.snapshots=1", "--json")
    assert rc == 0, err
    q = json.loads(out)  # strict JSON: an overflowed quantity is null
    assert q["steps"] == 1


@pytest.mark.slow  # runs the case (not the fast tier)
def test_the_duration_is_run_to_the_step_not_rounded_to_chunks(tmp_path):
    from jaxdem.host.config import load_case
    from jaxdem.host.runner import run_case
    case = load_case(SMALL.replace("duration = 2.0e-5", "duration = 6.0e-6"), is_text=True)  # the base run's chunks
    steps = case.resolved.steps
    assert steps == int(np.ceil(6.0e-6 / case.resolved.dt)) and steps % 100  # the last chunk is a short one
    summary = run_case(case, str(tmp_path / "run"), make_figures=False)
    state, _ = read_checkpoint(str(tmp_path / "run" / "checkpoint.h5"))
    assert int(state.step) == summary["steps"] == steps
    assert 6.0e-6 <= summary["time_s"] < 6.0e-6 + case.resolved.dt


# -- resume checks what it loads ---------------------------------------------------------------------------
def _edit_checkpoint(d, dataset, edit):
    with h5py.File(d / "checkpoint.h5", "a") as f:
        a = f["state"][dataset][()]
        edit(a)
        f["state"][dataset][...] = a


@on_base_run
@pytest.mark.parametrize("dataset, edit, words", [
    ("particles/position", lambda a: a.__setitem__((3, 0), np.nan), ["particles/position", "non-finite", "particle 3"]),
    ("particles/position", lambda a: a.__setitem__((3, 2), 2.6e305), ["particles/position", "outside the domain"]),
    ("particles/orientation", lambda a: a.__setitem__((5, 0), 3.0), ["particles/orientation", "unit quaternion"]),
    ("particles/velocity", lambda a: a.__setitem__((2, 1), np.inf), ["particles/velocity", "non-finite"]),
    ("neighbors/i", lambda a: a.__setitem__(0, 10 ** 6), ["neighbors/i", "outside"]),
])
@pytest.mark.slow
def test_resume_refuses_a_damaged_state(base_run, tmp_path, capsys, dataset, edit, words):
    path, _ = base_run
    d = copy_run(base_run, tmp_path)
    _edit_checkpoint(d, dataset, edit)
    before = state_of(d)
    rc, _, err = cli(capsys, "run", path, "--out", d, "--resume", "--no-progress", "--set", "run.duration=3e-5")
    assert_clean_error(rc, err, 2, [str(d / "checkpoint.h5")] + words)
    assert state_of(d) == before


@on_base_run
@pytest.mark.slow
def test_a_failed_resume_leaves_the_stored_case_and_summary(base_run, tmp_path, capsys):
    path, _ = base_run
    d = copy_run(base_run, tmp_path)
    _edit_checkpoint(d, "particles/velocity", lambda a: a.__setitem__((0, 2), -1e3))  # into the floor at once
    keep = {f: state_of(d)[f] for f in ("checkpoint.h5", "summary.json")}
    with h5py.File(d / "run.h5") as f:
        case_before = f.attrs["case"]
    rc, _, err = cli(capsys, "run", path, "--out", d, "--resume", "--no-progress", "--set", "run.duration=3e-5")
    assert_clean_error(rc, err, 3, ["checkpoint_failure.h5", "--force"])
    with h5py.File(d / "run.h5") as f:
        assert f.attrs["case"] == case_before
    assert {f: state_of(d)[f] for f in keep} == keep


@on_base_run
@pytest.mark.slow
def test_resuming_a_finished_run_changes_nothing(base_run, tmp_path, capsys):
    path, _ = base_run
    d = copy_run(base_run, tmp_path)
    before = state_of(d)
    rc, _, err = cli(capsys, "run", path, "--out", d, "--resume", "--no-progress")
    assert rc == 0, err
    assert state_of(d) == before


# -- no traceback without --debug ----------------------------------------------------------------------------
def _damaging_offset(h5):
    """An offset in ``h5`` where 64 bytes of 0xff make h5py raise RuntimeError on reading the groups."""
    data = h5.read_bytes()
    for off in range(0, min(len(data), 20000), 97):
        probe = h5.parent / "probe.h5"
        probe.write_bytes(data[:off] + b"\xff" * 64 + data[off + 64:])
        try:
            with h5py.File(probe, "r") as f:
                for n in f["snapshots"]:
                    [f["snapshots"][n][k][()] for k in f["snapshots"][n]]
                [f["timeseries"][k][()] for k in f["timeseries"]]
        except RuntimeError:
            probe.unlink()
            return off
        except Exception:
            pass
        probe.unlink()
    raise AssertionError("no offset found that damages the HDF5 internals")


@on_base_run
@pytest.mark.slow
def test_damaged_hdf5_internals_are_clean_errors(base_run, tmp_path, capsys):
    d = copy_run(base_run, tmp_path)
    h5 = d / "run.h5"
    off = _damaging_offset(h5)
    data = h5.read_bytes()
    h5.write_bytes(data[:off] + b"\xff" * 64 + data[off + 64:])
    before = state_of(d)
    for args in (["analyze", d], ["plot", d]):
        rc, _, err = cli(capsys, *args)
        assert_clean_error(rc, err, 2, [str(h5)])
        assert state_of(d) == before


@on_base_run
@pytest.mark.slow
def test_a_full_disk_is_a_clean_error_and_keeps_the_last_checkpoint(base_run, tmp_path, capsys, monkeypatch):
    import errno
    from jaxdem.host import io
    path, _ = base_run
    d = copy_run(base_run, tmp_path)
    keep = state_of(d)["checkpoint.h5"]

    def full(group, obj):
        group.create_dataset("filler", data=np.zeros(1000))
        raise OSError(errno.ENOSPC, "No space left on device")
    monkeypatch.setattr(io, "_save_tree", full)
    rc, _, err = cli(capsys, "run", path, "--out", d, "--resume", "--no-progress", "--set", "run.duration=3e-5")
    assert_clean_error(rc, err, 2, ["no space left", "checkpoint.h5", "MB"])
    assert not (d / "checkpoint.h5.tmp").exists()
    assert state_of(d)["checkpoint.h5"] == keep


def _read_only_dir(tmp_path):
    """A directory on a read-only file system (a tmpfs mounted read-only), or skip where none can be made."""
    d = tmp_path / "ro"
    d.mkdir()
    if subprocess.run(["mount", "-t", "tmpfs", "-o", "size=1m,ro", "tmpfs", str(d)], capture_output=True).returncode:
        pytest.skip("cannot mount a read-only file system here")
    return d


def test_a_read_only_out_is_named_as_such(tmp_path, capsys):
    d = _read_only_dir(tmp_path)
    try:
        path = _sweep_case(tmp_path)
        rc, _, err = cli(capsys, "run", path, "--out", d, "--no-progress")
        assert_clean_error(rc, err, 2, [str(d), "read-only"])
        assert "not a readable" not in err
    finally:
        subprocess.run(["umount", str(d)])


@pytest.mark.slow
def test_ctrl_c_during_start_up_stops_with_130(tmp_path):
    path = _sweep_case(tmp_path)
    d = tmp_path / "run"
    proc = _jaxdem("run", path, "--out", d, "--no-progress")
    time.sleep(1.5)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=300)
    assert proc.returncode == 130, err
    assert "Traceback" not in err and "Exception ignored" not in err
    if (d / "run.h5").exists():  # interrupted once the run was set up: a checkpoint to resume from
        assert (d / "checkpoint.h5").exists() and "--resume" in err


# -- the calibration commands validate like case files -------------------------------------------------------
@pytest.mark.parametrize("args, words", [
    (["sweep", "--param", "youngs_modulus", "--values", "-1", "0", "--out", "OUT"], ["--values", "-1.0", "> 0"]),
    (["verify", "--sigmas", "-1", "--out", "OUT"], ["--sigmas", "-1.0"]),
    (["verify", "--sigmas", "nan", "--out", "OUT"], ["--sigmas", "nan", "finite"]),
    (["equivalent", "--gamma", "0.004", "--superquadric", "1e-6", "1e-6", "1e-6", "1", "1"], ["n1", "1.0", "[2, 100]"]),
    (["equivalent", "--gamma", "-0.004"], ["--gamma", "-0.004", ">= 0"]),
    (["fit", "--vary", "surface_energy", "--target-model", "force_model.model=jkr+vdv"], ["jkr+vdv"]),
])
def test_calibration_commands_refuse_values_a_case_would(tmp_path, capsys, args, words):
    from calibration.cli import main as calibrate
    out = tmp_path / "out"
    rc = calibrate([str(out) if a == "OUT" else a for a in args])
    _, err = capsys.readouterr()
    assert_clean_error(rc, err, 2, words)
    assert not out.exists()


# -- a blown-up run says what to do --------------------------------------------------------------------------
@pytest.mark.slow
def test_a_blown_up_run_says_to_start_again_with_force(tmp_path, capsys):
    path = _sweep_case(tmp_path)
    d = tmp_path / "run"
    sets = ["--set", "run.max_overlap_fraction=1e-9", "--set", "run.checkpoint_every=100"]
    rc, _, err = cli(capsys, "run", path, "--out", d, "--no-progress", *sets)
    assert_clean_error(rc, err, 3, ["checkpoint_failure.h5", "--force"])
    assert not (d / "checkpoint.h5").exists()
    for extra, words in (([], ["without a checkpoint", "--force"]), (["--resume"], ["checkpoint_failure.h5", "--force"])):
        rc, _, err = cli(capsys, "run", path, "--out", d, "--no-progress", *sets, *extra)
        assert_clean_error(rc, err, 2, words)
        assert "continue it with --resume" not in err


# -- small ones ------------------------------------------------------------------------------------------------
def test_a_byte_order_mark_is_read_as_text(tmp_path, capsys):
    path = tmp_path / "c.toml"
    path.write_bytes(b"\xef\xbb\xbf" + SMALL.encode())
    rc, _, err = cli(capsys, "info", path)
    assert rc == 0, err


def test_resume_into_a_missing_directory_creates_nothing(tmp_path, capsys):
    path = _sweep_case(tmp_path)
    for command in ("run", "sweep"):
        out = tmp_path / f"missing_{command}"
        rc, _, err = cli(capsys, command, path, "--out", out, "--resume",
                         *(["--vary", "material.friction=0.3,0.4"] if command == "sweep" else []))
        assert_clean_error(rc, err, 2, [str(out), "does not exist"])
        assert not out.exists()


def test_a_text_key_takes_its_value_as_text(tmp_path, capsys):
    from jaxdem.host.config import load_case
    path = _sweep_case(tmp_path)
    assert load_case(str(path), ["run.name=123"])["run"]["name"] == "123"
    rc, _, err = cli(capsys, "info", path, "--set", "particles.shape=1")
    assert_clean_error(rc, err, 2, ["[particles] shape = '1'", "one of"])
