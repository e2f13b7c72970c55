"""The paper's studies as case files: every paper and mini case validates and carries the paper's numbers."""
import glob
import math
import os

import pytest

from jaxdem.host.config import ConfigError, load_case, particle_volume_of
from jaxdem.host.sweep import expand

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
STUDIES = ["4_1_1_at_once_dense", "4_1_2_at_once_sparse", "4_2_1_stream_vs_at_once", "4_2_2_velocity_fluctuation",
           "4_2_3_domain_size", "4_2_4_force_model_equivalence"]


@pytest.mark.parametrize("scale", ["paper", "mini"])
@pytest.mark.parametrize("study", STUDIES)
def test_every_study_has_a_valid_case_and_sweep(scale, study):
    path = os.path.join(ROOT, "cases", scale, f"{study}.toml")
    case = load_case(path)
    assert case["particles"]["shape"] == "superquadric" and case["particles"]["n1"] == 8.0
    members = expand(path)
    assert len(members) >= 2
    if scale == "mini":
        header = open(path).read().split("[run]")[0]
        assert "Reduced:" in header and f"cases/paper/{study}.toml" in header


def test_paper_cases_carry_the_papers_numbers():
    e = 3e-6
    c = load_case(os.path.join(ROOT, "cases", "paper", "4_1_1_at_once_dense.toml"))
    vol = c["domain"]["lx"] * c["domain"]["ly"] * c["domain"]["lz"]
    assert c["domain"]["lz"] == pytest.approx(227 * e) and c["domain"]["lx"] == pytest.approx(20 * e)
    assert c["particles"]["count"] * particle_volume_of(c) / vol == pytest.approx(0.2, rel=1e-4)
    c = load_case(os.path.join(ROOT, "cases", "paper", "4_1_2_at_once_sparse.toml"))
    vol = c["domain"]["lx"] * c["domain"]["ly"] * c["domain"]["lz"]
    assert c["particles"]["count"] * particle_volume_of(c) / vol == pytest.approx(0.0034, rel=0.01)
    rates = {s: load_case(os.path.join(ROOT, "cases", "paper", f"{s}.toml"))["insertion"]["mass_flow_rate"]
             for s in STUDIES[2:]}
    assert rates["4_2_1_stream_vs_at_once"] == 3.145e-9
    assert rates["4_2_2_velocity_fluctuation"] == 8.206e-7
    assert rates["4_2_4_force_model_equivalence"] == 2.954e-7
    members = expand(os.path.join(ROOT, "cases", "paper", "4_2_3_domain_size.toml"))
    for assign, case in members:  # the flow rate scales with (N / 100)^2
        n = case["domain"]["lx"] / (2 * 1.5e-6)
        assert case["insertion"]["mass_flow_rate"] == pytest.approx(8.206e-7 * (n / 100) ** 2, rel=1e-5)
    table3 = [(m["force_model"]["model"], m["material"]["surface_energy"])
              for _, m in expand(os.path.join(ROOT, "cases", "paper", "4_2_4_force_model_equivalence.toml"))]
    assert table3 == [("jkr", 0.0), ("jkr+vdw", 0.0), ("jkr", 0.00105), ("jkr+vdw", 0.0004), ("jkr", 0.0105),
                      ("jkr+vdw", 0.004)]
    c = load_case(os.path.join(ROOT, "cases", "paper", "4_2_2_velocity_fluctuation.toml"))
    lo = c["insertion"]["factory_center"] - c["insertion"]["factory_height"] / 2
    assert c["insertion"]["factory_height"] == pytest.approx(267 * e) and lo + 267 * e / 2 == pytest.approx(13133 * e)
    assert math.isclose(c["analysis"]["falling_z_min"], 1e-3) and math.isclose(c["analysis"]["falling_z_max"], 2e-3)


def test_sweep_tables_are_checked(tmp_path):
    path = os.path.join(ROOT, "cases", "mini", "4_2_4_force_model_equivalence.toml")
    with pytest.raises(ConfigError, match=r"zip = true needs lists of one length"):
        expand(path, ["material.surface_energy=0,0.004", "material.friction=0.5"], zip_lists=True)
    with pytest.raises(ConfigError, match=r"--vary 'material.friction' is not allowed"):
        expand(path, ["material.friction"])
    assert len(expand(path, ["material.surface_energy=0,0.004", "material.friction=0.3,0.5"])) == 4  # product
    with pytest.raises(ConfigError, match=r"\[sweep\] vary = \[1\]"):
        load_case(path, ["sweep.vary=[1]"])


def test_case_files_in_the_package_and_cases_all_validate():
    paths = glob.glob(os.path.join(ROOT, "jaxdem", "cases", "*.toml")) + glob.glob(
        os.path.join(ROOT, "calibration", "cases", "*.toml")) + glob.glob(os.path.join(ROOT, "cases", "*", "*.toml"))
    assert len(paths) >= 3 + 13
    for p in paths:
        load_case(p)
