"""What real readers make of a run's files: meshio and ParaView read run.xdmf, the ParaView script
draws the particles as their shapes, snapshot.png draws true cross-sections."""
import json
import math
import os
import shutil
import subprocess
import sys

import h5py
import numpy as np
import pytest

from jaxdem.host.cli import main
from jaxdem.analysis.plots import particle_sections

CUBES = """
[run]
name = "cubes"
duration = 2.0e-5
chunk_steps = 100
snapshots = 2
progress = false
[material]
surface_energy = 0.004
[particles]
shape = "superquadric"
count = 20
[domain]
lx = 24e-6
ly = 24e-6
lz = 60e-6
[insertion]
z_min = 5e-6
v_ad = 0.5
v_vf = 0.5
"""
HERE = os.path.dirname(os.path.abspath(__file__))


pytestmark_cube = pytest.mark.xdist_group("cube_run")  # one worker makes the run for the tests that read it


@pytest.fixture(scope="module")
def cube_run(tmp_path_factory):
    root = tmp_path_factory.mktemp("cubes")
    (root / "c.toml").write_text(CUBES)
    assert main(["run", str(root / "c.toml"), "--out", str(root / "run"), "--no-progress"]) == 0
    return root / "run"


@pytestmark_cube
@pytest.mark.slow
def test_meshio_reads_every_snapshot(cube_run):
    meshio = pytest.importorskip("meshio")
    with h5py.File(cube_run / "run.h5") as f:
        names = sorted(f["snapshots"])
        want = [f["snapshots"][k]["position"][()] for k in names]
        times = [float(f["snapshots"][k].attrs["time"]) for k in names]
    with meshio.xdmf.TimeSeriesReader(str(cube_run / "run.xdmf")) as r:
        points, cells = r.read_points_cells()
        assert points.shape == (20, 3) and cells[0].type == "vertex" and len(cells[0].data) == 20
        assert r.num_steps == len(names) == 2  # [run] snapshots = 2
        for k in range(r.num_steps):
            t, point_data, _ = r.read_data(k)
            assert t == times[k]
            np.testing.assert_array_equal(point_data["position"], want[k])
            assert point_data["orientation"].shape == (20, 4) and point_data["shape"].shape == (20, 5)
            assert np.all(point_data["active"] == 1)


@pytestmark_cube
@pytest.mark.slow
def test_xdmf_precision_follows_the_dtype(cube_run):
    text = (cube_run / "run.xdmf").read_text()
    first = sorted(h5py.File(cube_run / "run.h5")["snapshots"])[0]
    assert f'NumberType="UInt" Precision="1" Format="HDF">run.h5:/snapshots/{first}/active' in text
    assert f'NumberType="Float" Precision="8" Format="HDF">run.h5:/snapshots/{first}/position' in text
    assert 'TopologyType="Polyvertex" NumberOfElements="20" NodesPerElement="1"' in text


def _pvbatch():
    pv = shutil.which("pvbatch")
    if pv is None:
        pytest.skip("pvbatch (ParaView) is not installed")
    if os.environ.get("DISPLAY"):
        return [pv]
    xvfb = shutil.which("xvfb-run")
    if xvfb is None:
        pytest.skip("no display and no xvfb-run for pvbatch")
    return [xvfb, "-a", "-s", "-screen 0 1280x1280x24", pv]


X_FAILURES = ("Xvfb failed to start", "bad X server connection", "CreateAWindow")  # the X server, not our code


def _run_pvbatch(pv, args):
    """pvbatch ARGS; started again (up to twice) if it could not open its window on the X server."""
    for _ in range(3):
        out = subprocess.run(pv + args, capture_output=True, text=True, timeout=300)
        if out.returncode == 0 or not any(m in out.stderr for m in X_FAILURES):
            return out
    return out


@pytestmark_cube
@pytest.mark.slow
def test_paraview_default_reader_and_glyphs(cube_run):
    pv = _pvbatch()
    out = _run_pvbatch(pv, [os.path.join(HERE, "paraview_check.py"), str(cube_run)])
    assert out.returncode == 0, out.stderr[-2000:]
    got = json.loads([line for line in out.stdout.splitlines() if line.startswith("{")][-1])
    assert got["reader"] == "Xdmf3ReaderS"
    assert len(got["steps"]) >= 3 and all(n_points == n_cells == 20 for _, n_points, n_cells in got["steps"])
    assert got["legacy"] == [20, 20]
    # half-axes (3, 2, 1) um, body x -> lab y, body y -> lab z, body z -> lab x
    np.testing.assert_allclose(got["glyph_bounds_um"], [-1, 1, -3, 3, -2, 2], atol=1e-6)
    png = cube_run / "paraview.png"
    out = _run_pvbatch(pv, [os.path.join(HERE, "..", "tools", "paraview_cubes.py"), str(cube_run)])
    assert out.returncode == 0, out.stderr[-2000:]
    assert "(20 particles" in out.stdout
    import matplotlib.image as mpimg
    img = mpimg.imread(png)[..., :3]
    drawn = np.mean(np.abs(img - img[0, 0]).sum(-1) > 0.05)
    assert 0.005 < drawn < 0.5  # separate cubes on the background, not an empty or a filled view


def _polygon_area(p):
    x, z = p[:, 0], p[:, 1]
    return 0.5 * abs(np.dot(x, np.roll(z, 1)) - np.dot(z, np.roll(x, 1)))


def test_snapshot_sections_are_the_true_cross_sections():
    a = 1.5e-6
    # an axis-aligned n = 8 cube cut through its centre: a superellipse of area 4 a^2 G(1 + 1/n)^2 / G(1 + 2/n)
    idx, polys = particle_sections([[5e-6, 3e-6, 4e-6]], [[1.0, 0, 0, 0]], [[a, a, a, 8.0, 8.0]], 3e-6, n_angles=360)
    exact = 4 * a * a * math.gamma(1 + 1 / 8) ** 2 / math.gamma(1 + 2 / 8)
    assert list(idx) == [0] and _polygon_area(polys[0]) == pytest.approx(exact, rel=1e-3)
    assert polys[0][:, 0].max() - 5e-6 == pytest.approx(a, rel=1e-9)
    # the same cube turned 45 degrees about y: its section reaches out along the diagonal
    q = [math.cos(math.pi / 8), 0.0, math.sin(math.pi / 8), 0.0]
    _, polys = particle_sections([[5e-6, 3e-6, 4e-6]], [q], [[a, a, a, 8.0, 8.0]], 3e-6, n_angles=360)
    assert _polygon_area(polys[0]) == pytest.approx(exact, rel=1e-3)
    reach = (polys[0][:, 0].max() - 5e-6) / a  # support of |x|^8 + |z|^8 = 1 along the diagonal: 2^(3/8)
    assert reach == pytest.approx(2 ** (3 / 8), rel=1e-3)
    # a sphere cut at distance d from its centre: a circle of radius sqrt(r^2 - d^2); one missed entirely
    r, d = 1.8e-6, 1.0e-6
    idx, polys = particle_sections([[5e-6, 3e-6 + d, 4e-6], [9e-6, 3e-6 + 2 * r, 4e-6]], [[1.0, 0, 0, 0]] * 2,
                                   [[r, r, r, 2.0, 2.0]] * 2, 3e-6, n_angles=360)
    assert list(idx) == [0] and _polygon_area(polys[0]) == pytest.approx(math.pi * (r * r - d * d), rel=1e-3)



def test_the_3d_view_draws_points_on_each_true_surface():
    """snapshot.png's 3D view: every point of a body's mesh lies on its surface (the inside function of paper
    Eq. 4 equals 1), for the paper's cube, an elongated n = (4, 3) body and a sphere; the mesh spans the
    half-axes."""
    from jaxdem.analysis.plots import _inside, superquadric_surface
    for shape in ([1.5e-6, 1.5e-6, 1.5e-6, 8.0, 8.0], [1.0e-6, 1.5e-6, 2.2e-6, 4.0, 3.0], [1.8e-6] * 3 + [2.0, 2.0]):
        pts = superquadric_surface(shape, n_eta=13, n_omega=17)
        f = _inside(pts, np.asarray(shape)[None, None, :])
        np.testing.assert_allclose(f, 1.0, rtol=0, atol=1e-9)
        for k in range(3):
            assert np.abs(pts[..., k]).max() == pytest.approx(shape[k], rel=1e-9)

@pytestmark_cube
@pytest.mark.slow
def test_every_dataset_of_run_h5_says_its_unit_and_what_it_holds(cube_run):
    import h5py
    from jaxdem.host.io import DESCRIBED
    with h5py.File(os.path.join(str(cube_run), "run.h5")) as f:
        assert "SI" in f.attrs["units"]
        names = []
        f.visititems(lambda n, o: names.append(n) if isinstance(o, h5py.Dataset) else None)
        assert len(names) > 12
        for n in names:
            d = f[n]
            assert d.attrs["description"] == DESCRIBED[n.split("/")[-1]][1] and "unit" in d.attrs, n
        first = sorted(f["snapshots"])[0]
        assert "(w, x, y, z)" in f["snapshots"][first]["orientation"].attrs["description"]


@pytestmark_cube
@pytest.mark.slow
def test_run_h5_says_its_box_walls_and_conventions_and_counts_are_integers(cube_run):
    with h5py.File(os.path.join(str(cube_run), "run.h5")) as f:
        np.testing.assert_array_equal(f.attrs["box_m"], [24e-6, 24e-6, 60e-6])
        assert "floor: point (0.0, 0.0, 0.0) m" in f.attrs["walls"] and "lid: point" in f.attrs["walls"]
        assert f.attrs["quaternion"].startswith("(w, x, y, z)") and f.attrs["precision"].startswith("double")
        assert "n1, n2" in f.attrs["shape_columns"]
        for name in ("step", "contacts", "wall_contacts", "n_active", "n_builds"):
            assert f["timeseries"][name].dtype == np.int64, name
        assert f["timeseries"]["time"].dtype == np.float64
        assert len(f["snapshots"]) == 2  # [run] snapshots = 2: the second at the end of the run
        last = f["snapshots"][sorted(f["snapshots"])[-1]]
        assert int(last.attrs["step"]) == int(f["timeseries"]["step"][-1])
    for name in ("summary.json", "analysis.json"):  # strict JSON: an undefined number is null, never NaN
        json.loads((cube_run / name).read_text(), parse_constant=lambda c: pytest.fail(f"{name} holds {c}"))


def test_results_files_hold_null_for_an_undefined_number_and_read_back_nan(tmp_path):
    from jaxdem.host.strict_json import read_json, write_json
    write_json(tmp_path / "r.json", {"phi": float("nan"), "series": [0.5, np.float64("inf")], "n": np.int64(3),
                                     "nested": {"share": None, "z": np.array([1.0, np.nan])}})
    assert json.loads((tmp_path / "r.json").read_text()) == {"phi": None, "series": [0.5, None], "n": 3,
                                                             "nested": {"share": None, "z": [1.0, None]}}
    back = read_json(tmp_path / "r.json")
    assert math.isnan(back["phi"]) and back["series"][0] == 0.5 and math.isnan(back["nested"]["z"][1])


def test_time_series_rows_append_and_a_resume_drops_the_rows_past_its_checkpoint(tmp_path):
    """run.h5's series grow by one row per record; a resumed writer's first row (step 300 after rows to step
    500) replaces the rows from step 300 on, and a cut-short write (one series a row longer) is trimmed."""
    from jaxdem.host.io import TIMESERIES, RunWriter
    w = RunWriter(str(tmp_path), "[run]\n", 1e-9)
    row = lambda step: {name: float(step) for name in TIMESERIES}  # noqa: E731
    for step in range(100, 600, 100):
        w._append_row(row(step))
    with h5py.File(w.path, "a") as f:
        assert list(f["timeseries"]["step"][()]) == [100, 200, 300, 400, 500]
        f["timeseries"]["time"].resize((6,))  # a write cut short after one series
    resumed = RunWriter(str(tmp_path), "[run]\n", 1e-9, append=True, resume_step=200)
    resumed._append_row(row(300))
    resumed._append_row(row(400))
    with h5py.File(w.path) as f:
        for name in TIMESERIES:
            assert list(f["timeseries"][name][()]) == [100, 200, 300, 400], name
