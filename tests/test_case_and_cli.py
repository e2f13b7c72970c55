"""Case-file validation, the CLI, output files, failure handling and bit-identical restarts."""
import json
import os

import h5py
import numpy as np
import pytest

from jaxdem.host.cli import main
from jaxdem.host.config import ConfigError, check_resume, load_case, stored_case, to_toml
from jaxdem.host.io import load_run, read_checkpoint
from jaxdem.host.run_dir import RUN_FIGURES
from jaxdem.host.runner import run_case
from jaxdem.host.config import replace

from helpers import SMALL_CASE as SMALL


def case(*overrides):
    return load_case(SMALL, overrides, is_text=True)


@pytest.mark.parametrize("override, words", [
    ("material.youngs_modulus=-5e6", ["[material] youngs_modulus", "-5000000.0", "> 0"]),
    ("material.restitution=1.5", ["restitution", "1.5", "(0, 1]"]),
    ("material.restitution=0", ["restitution", "0", "(0, 1]"]),
    ("material.surface_energy=-0.1", ["surface_energy", "-0.1", ">= 0"]),
    ("material.youngs=1", ["unknown key", "youngs", "allowed keys"]),
    ("domain.lx=1e-6", ["[domain] lx", "1e-06", "smaller than a particle"]),
    ("domain.lx=8e-6", ["[domain] lx", "twice"]),
    ("run.dt=1e-6", ["[run] dt", "1e-06", "stability limit"]),
    ("force_model.model=\"mindlin\"", ["force_model", "mindlin", "hertz", "dmt", "vdw"]),
    ("force_model.model=\"jkr+dmt\"", ["force_model", "jkr+dmt", "non-bonded", "vdw"]),
    ("particles.count=2.5", ["count", "2.5", "integer"]),
    ("insertion.z_min=1.0", ["[insertion]", "z_min"]),
])
def test_bad_input_names_key_value_and_allowed(override, words):
    with pytest.raises(ConfigError) as exc:
        case(override)
    for w in words:
        assert w in str(exc.value)


def test_missing_key_and_unknown_section():
    with pytest.raises(ConfigError, match=r"missing key \[run\] duration"):
        load_case(SMALL.replace("duration = 2.0e-5", ""), is_text=True)
    with pytest.raises(ConfigError, match=r"unknown section \[mesh\]"):
        load_case(SMALL + "\n[mesh]\nx = 1\n", is_text=True)


def test_cli_info_and_errors(tmp_path, capsys):
    path = tmp_path / "c.toml"
    path.write_text(SMALL)
    assert main(["info", str(path), "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["time step [s]"] == pytest.approx(0.2 * info["Rayleigh time [s]"])
    assert info["largest JKR attraction (8/9) F_c [N]"] == pytest.approx(8 / 9 * 3 * np.pi * 0.004 * 0.91e-6)
    assert main(["info", str(path), "--set", "material.poisson_ratio=0.7"]) == 2
    assert "poisson_ratio = 0.7" in capsys.readouterr().err


def test_a_bad_choice_of_xla_emitters_is_refused_by_name(tmp_path, capsys, monkeypatch):
    monkeypatch.setenv("JAXDEM_XLA_EMITTERS", "mlir")
    assert main(["run", str(tmp_path / "none.toml"), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err
    assert "JAXDEM_XLA_EMITTERS = 'mlir' is not allowed" in err and "auto, llvm, xla" in err
    assert not (tmp_path / "out").exists()  # refused before anything was read or written


@pytest.mark.slow
def test_run_writes_outputs_and_restart_is_bit_identical(tmp_path):
    c = case()
    full = run_case(c, str(tmp_path / "full"), make_figures=False)
    run = load_run(str(tmp_path / "full"))
    assert run.timeseries["step"][-1] == full["steps"]
    assert len(run.snapshot_names) >= 2 and "case" in h5py.File(run.path).attrs
    assert os.path.exists(tmp_path / "full" / "summary.json")
    # stop half-way (a shorter duration, same chunks), then resume with the full duration
    half = replace(c, {"run.duration": c["run"]["duration"] / 2})
    run_case(half, str(tmp_path / "split"), make_figures=False)
    resumed = run_case(c, str(tmp_path / "split"), resume=True, make_figures=False)
    assert resumed["steps"] == full["steps"]
    a, _ = read_checkpoint(str(tmp_path / "full" / "checkpoint.h5"))
    b, _ = read_checkpoint(str(tmp_path / "split" / "checkpoint.h5"))
    for x, y in zip(__import__("jax").tree.leaves(a), __import__("jax").tree.leaves(b)):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))


@pytest.mark.slow
def test_blow_up_stops_with_step_particle_and_checkpoint(tmp_path, capsys):
    path = tmp_path / "c.toml"
    # far too soft for the impact speed: the overlap exceeds 5 % of the radius
    path.write_text(SMALL.replace("v_ad = 0.5", "v_ad = 3.0"))
    rc = main(["run", str(path), "--out", str(tmp_path / "o"), "--no-progress",
               "--set", "run.max_overlap_fraction=0.05", "--set", "material.youngs_modulus=5e5"])
    err = capsys.readouterr().err
    assert rc == 3
    assert "stopped at step" in err and "particle" in err and "overlap" in err
    ck = tmp_path / "o" / "checkpoint_failure.h5"
    assert ck.exists()
    state, attrs = read_checkpoint(str(ck))
    assert int(state.step) < int(attrs["failed_step"])
    assert np.all(np.isfinite(np.asarray(state.particles.position)))


@pytest.mark.slow
def test_superquadric_case_runs_a_cube_pour(tmp_path):
    c = case("particles.shape=\"superquadric\"", "particles.count=20", "run.duration=9.3e-6",
             "insertion.z_min=5e-6")
    s = run_case(c, str(tmp_path / "cubes"), make_figures=False)
    assert s["shape"] == "superquadric" and s["particles"] == 20
    state, _ = read_checkpoint(str(tmp_path / "cubes" / "checkpoint.h5"))
    p = state.particles
    np.testing.assert_allclose(np.asarray(p.shape)[:, 3:], 8.0)
    assert np.all(np.abs(np.linalg.norm(np.asarray(p.orientation), axis=1) - 1) < 1e-12)
    assert float(np.asarray(p.radius)[0]) == pytest.approx(1.8228e-6, rel=1e-4)  # volume-equivalent
    assert int(state.pair_stats.failures) == 0


def test_superquadric_keys_are_validated():
    with pytest.raises(ConfigError, match=r"n1 = 1.5"):
        case("particles.shape=\"superquadric\"", "particles.n1=1.5")
    with pytest.raises(ConfigError, match=r"shape = 'cube'"):
        case("particles.shape=\"cube\"")


def test_seeds_sweep_members_batch_together_and_aggregate(tmp_path):
    from jaxdem.host.ensemble import batch_key
    from jaxdem.host.sweep import expand, seed_statistics
    path = tmp_path / "c.toml"
    path.write_text(SMALL + '[sweep]\nvary = ["material.friction=0.3,0.5"]\nseeds = 3\n')
    members = expand(str(path), overrides=["run.seed=4"])
    assert [dict(a)["run.seed"] for a, _ in members] == [4, 5, 6, 4, 5, 6]
    assert [c["run"]["seed"] for _, c in members] == [4, 5, 6, 4, 5, 6]
    assert len({batch_key(c) for _, c in members}) == 1  # seeds and materials share one vmapped batch
    with pytest.raises(ConfigError, match="seeds = 3 is not allowed together with a varied run.seed"):
        expand(str(path), ["run.seed=1,2"])
    phi = [0.30, 0.33, 0.36, 0.20, 0.25, 0.21]
    records = [{"values": dict(a), "summary": {"bed_packing_fraction_robust": p}} for (a, _), p in zip(members, phi)]
    rows = seed_statistics(records)
    assert [r["values"] for r in rows] == [{"material.friction": 0.3}, {"material.friction": 0.5}]
    assert rows[0]["n"] == 3 and rows[0]["seeds"] == [4, 5, 6]
    assert rows[0]["mean"]["bed_packing_fraction_robust"] == pytest.approx(0.33)
    assert rows[0]["std"]["bed_packing_fraction_robust"] == pytest.approx(0.03)  # sample std (n - 1)
    assert rows[0]["sem"]["bed_packing_fraction_robust"] == pytest.approx(0.03 / np.sqrt(3))
    assert rows[1]["mean"]["bed_packing_fraction_robust"] == pytest.approx(0.22)
    assert rows[0]["mean"]["bed_height_m"] is None  # not in these summaries: null, not NaN


def test_seed_profiles_are_means_with_standard_errors(tmp_path):
    from jaxdem.host.sweep import seed_profiles, seed_profiles_figure
    records = []
    for seed, phi in ((0, [0.3, 0.2]), (1, [0.5, 0.4, 0.1]), (2, [0.4, 0.3])):
        d = tmp_path / f"seed={seed}"
        d.mkdir()
        (d / "analysis.json").write_text(json.dumps({"profile_z_m": [3e-6, 9e-6, 15e-6][:len(phi)], "profile_phi": phi}))
        records.append({"values": {"material.friction": 0.5, "run.seed": seed}, "dir": str(d)})
    (z, mean, sem, n), = seed_profiles(records).values()
    assert n == 3 and np.allclose(z, [3e-6, 9e-6, 15e-6])
    np.testing.assert_allclose(mean, [0.4, 0.3, 0.1 / 3])  # a bed that does not reach a slab adds 0 there
    np.testing.assert_allclose(sem, [0.1 / np.sqrt(3), 0.1 / np.sqrt(3), np.std([0, 0.1, 0], ddof=1) / np.sqrt(3)])
    assert os.path.getsize(seed_profiles_figure(records, str(tmp_path))) > 1000


def test_readme_case_reference_is_the_schema():
    """The README's case-file table is `jaxdem keys` (config.SCHEMA), line for line."""
    import os
    from jaxdem.host.config import reference_markdown
    readme = open(os.path.join(os.path.dirname(__file__), "..", "README.md"), encoding="utf-8").read()
    missing = [line for line in reference_markdown().splitlines() if line.strip() and line not in readme]
    assert not missing, f"README.md lacks these lines of `jaxdem keys`: {missing}"


def test_a_run_stored_with_the_former_stragglers_default_resumes_only_with_it_named():
    """Runs made before "next_step" became the default store stragglers = "solve": a resume under the new
    default is refused naming the key and both values (README, Resume), and goes on with it set."""
    cubes = SMALL.replace("[particles]\n", '[particles]\nshape = "superquadric"\n')
    assert load_case(cubes, is_text=True)["particles"]["stragglers"] == "next_step"
    stored = stored_case(to_toml(load_case(cubes, ["particles.stragglers=solve"], is_text=True)))
    with pytest.raises(ConfigError, match=r'\[particles\] stragglers = "solve" there, "next_step" now'):
        check_resume(stored, load_case(cubes, is_text=True), "run.h5")
    check_resume(stored, load_case(cubes, ["particles.stragglers=solve"], is_text=True), "run.h5")


@pytest.mark.slow  # a run (not the fast tier)
def test_a_run_computes_each_bed_once_and_writes_its_summary_once(tmp_path, monkeypatch):
    """The post-run report (host/report.py): every snapshot's bed computed once, the final bed being the
    last snapshot's (not recomputed from the checkpoint), summary.json and analysis.json written once."""
    from jaxdem.analysis import run_analysis
    from jaxdem.host import io, report
    beds, writes = [], []
    real_bed, real_summary = run_analysis.snapshot_bed, io.write_summary
    monkeypatch.setattr(run_analysis, "snapshot_bed", lambda snap, c: beds.append(snap["step"]) or real_bed(snap, c))
    monkeypatch.setattr(report, "final_state_bed", lambda *a: pytest.fail("the final bed is the last snapshot's"))
    for module in (io, report):
        monkeypatch.setattr(module, "write_summary", lambda d, s: writes.append(d) or real_summary(d, s))
    out = tmp_path / "run"
    summary = run_case(case(), str(out))
    steps = [int(s) for s in load_run(str(out)).snapshot_names]
    assert sorted(beds) == steps and len(set(beds)) == len(beds)  # one bed per snapshot, none twice
    assert writes == [str(out)]
    stored = json.load(open(out / "summary.json"))
    assert set(stored) == set(summary) and stored["bed_particles"] == summary["bed_particles"]
    assert summary["figures"] and json.load(open(out / "analysis.json"))["bed_particles"] == summary["bed_particles"]
    assert {os.path.basename(f) for f in summary["figures"]} <= set(RUN_FIGURES)  # what --force and a resume clear


# the layers from the bottom up: a module may import its own layer and those below, never one above
LAYERS = ("jaxdem.device", "jaxdem.analysis", "jaxdem.host", "calibration")


def _project_imports():
    """{module: the project modules it imports}, every import statement counted (a function's too), read from
    the source by ``ast`` (nothing imported)."""
    import ast
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    paths = {}
    for top in ("jaxdem", "calibration"):
        for d, _, names in os.walk(os.path.join(root, top)):
            for f in (f for f in names if f.endswith(".py")):
                name = os.path.relpath(os.path.join(d, f), root)[:-3].replace(os.sep, ".")
                paths[name.removesuffix(".__init__")] = os.path.join(d, f)
    graph = {}
    for name, path in paths.items():
        package = name if path.endswith("__init__.py") else name.rpartition(".")[0]
        got = set()
        for node in ast.walk(ast.parse(open(path, encoding="utf-8").read())):
            if isinstance(node, ast.Import):
                got |= {a.name for a in node.names}
            elif isinstance(node, ast.ImportFrom):
                base = node.module or ""
                if node.level:  # from . / .. import: relative to the module's package
                    parts = package.split(".")
                    base = ".".join(parts[:len(parts) - node.level + 1] + ([base] if base else []))
                got |= {base} | {f"{base}.{a.name}" for a in node.names}
        graph[name] = {m for m in got if m in paths and m != name}
    return graph


def test_no_module_imports_a_layer_above_its_own_and_no_imports_run_in_a_circle():
    """device < analysis < host < calibration: device imports nothing of the other three, analysis nothing of
    host or calibration, host nothing of calibration; and no chain of imports comes back to where it started
    (a package importing its own modules is not a chain)."""
    graph = _project_imports()
    assert len(graph) > 60 and graph["jaxdem.host.driver"]  # the source was read
    layer = lambda m: next((k for k, top in enumerate(LAYERS) if m == top or m.startswith(top + ".")), None)  # noqa
    upward = [(m, t) for m, ts in graph.items() for t in ts
              if layer(m) is not None and layer(t) is not None and layer(t) > layer(m)]
    assert not upward, upward
    state, circles = {}, []

    def visit(m, path):
        state[m] = "open"
        for t in sorted(t for t in graph[m] if not t.startswith(m + ".")):
            if state.get(t) == "open":  # t is on the chain that led to m
                circles.append(path[path.index(t):] + [m, t])
            elif t not in state:
                visit(t, path + [m])
        state[m] = "done"
    for m in sorted(graph):
        if m not in state:
            visit(m, [])
    assert not circles, circles


def test_no_file_of_the_project_dates_its_text_by_rounds_of_work_or_cites_issue_numbers():
    """README, docs, results, code and tests say what the project is and measures now; when what happened
    goes in CHANGELOG.md and git (the one file left out here)."""
    import os
    import re
    import subprocess
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    try:
        files = subprocess.run(["git", "ls-files"], cwd=root, capture_output=True, text=True, check=True).stdout.split()
    except (OSError, subprocess.CalledProcessError):
        pytest.skip("not a git checkout")
    diary = re.compile(r"\bsessions?[- ]\d|\b(this|last|next|one|a|their|end-of-)[- ]?sessions?\b|\bround \d+ of work|"
                       r"\bissue #?\d+|\bwhen the issue was filed", re.IGNORECASE)
    hits = []
    for f in files:
        if f == "CHANGELOG.md" or not f.endswith((".py", ".md", ".toml", ".sh", ".ipynb", ".txt", ".cfg")):
            continue
        text = open(os.path.join(root, f), encoding="utf-8", errors="replace").read()
        for k, line in enumerate(text.splitlines(), 1):
            if diary.search(line) and "diary = re.compile" not in line and "r\"\\bissue" not in line:
                hits.append(f"{f}:{k}: {line.strip()[:100]}")
    assert not hits, "\n".join(hits)


@pytest.mark.slow  # a wheel build (seconds): not the fast tier
def test_the_wheel_bundles_the_examples_and_a_case_runs_by_name_from_elsewhere(tmp_path):
    """The wheel (the venv's `uv build`, or `pip wheel` where there is no uv: the same setuptools backend) holds
    the case files, the notebooks and the saved results' JSON; unpacked outside any checkout, `jaxdem info NAME`
    finds the bundled case from another directory, and `jaxdem examples DIR` copies them out (the notebooks then
    find them there)."""
    import subprocess
    import sys
    import zipfile
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    uv = os.path.join(os.path.dirname(sys.executable), "uv")  # `make` installs it: 2 s against pip's 7-24 s here
    build = [uv, "build", "--wheel", "-q", "-o"] if os.path.exists(uv) else \
        [sys.executable, "-m", "pip", "wheel", "--no-deps", "-q", "-w"]
    out = subprocess.run(build + [str(tmp_path / "whl"), root], capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr[-2000:]
    (wheel,) = (tmp_path / "whl").glob("jaxdem-*.whl")
    names = zipfile.ZipFile(wheel).namelist()
    assert "jaxdem/examples/cases/mini/4_1_1_at_once_dense.toml" in names
    assert "jaxdem/examples/notebooks/02_at_once_insertion.ipynb" in names
    assert "jaxdem/examples/docs/mini_results/4_1_1_at_once_dense/sweep.json" in names
    assert not [n for n in names if n.endswith((".png", ".h5"))]
    zipfile.ZipFile(wheel).extractall(tmp_path / "site")
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    env = dict(os.environ, PYTHONPATH=str(tmp_path / "site"))
    code = ("import jaxdem.host.cli as c, jaxdem.host.examples as e, sys; assert e.checkout_root() is None; "
            "sys.exit(c.main(sys.argv[1:]))")
    info = subprocess.run([sys.executable, "-c", code, "info", "mini/4_1_1_at_once_dense", "--json"], cwd=elsewhere,
                          env=env, capture_output=True, text=True, timeout=300)
    assert info.returncode == 0, info.stderr[-2000:]
    assert json.loads(info.stdout)["particles"] == 164
    copied = subprocess.run([sys.executable, "-c", code, "examples", "mine"], cwd=elsewhere, env=env,
                            capture_output=True, text=True, timeout=300)
    assert copied.returncode == 0, copied.stderr[-2000:]
    assert (elsewhere / "mine" / "cases" / "mini" / "4_1_1_at_once_dense.toml").is_file()
    root_of = subprocess.run([sys.executable, "-c", "import jaxdem.host.examples as e; print(e.examples_root())"],
                             cwd=elsewhere / "mine" / "notebooks", env=env, capture_output=True, text=True, timeout=300)
    assert root_of.stdout.strip() == str(elsewhere / "mine")  # the notebooks' studies.project_root
