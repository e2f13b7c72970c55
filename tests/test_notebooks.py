"""Every notebook executes (in a tiny mode) so they cannot rot.

The notebooks run one after another in one kernel (started once: its Python, JAX, jaxdem and matplotlib
imports and the programs it compiled are shared), each from an empty namespace (``%reset -f`` and every
figure closed before its first cell): a notebook that used a name another one defined fails here.
"""
import glob
import os

import nbformat
import pytest
from jupyter_client.manager import KernelManager
from nbclient import NotebookClient

HERE = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
NOTEBOOKS = sorted(glob.glob(os.path.join(HERE, "notebooks", "*.ipynb")))
FRESH = "get_ipython().run_line_magic('reset', '-f')\nimport matplotlib.pyplot\nmatplotlib.pyplot.close('all')"

pytestmark = pytest.mark.xdist_group("notebooks")  # one worker, one kernel


@pytest.fixture(scope="module")
def kernel():
    km = KernelManager(kernel_name="python3")
    km.start_kernel(cwd=HERE, env=dict(os.environ, JAXDEM_NOTEBOOK_TINY="1"))
    yield km
    km.shutdown_kernel()  # asked, not killed: the kernel's exit removes its tiny runs (studies.tiny_runs_dir)


@pytest.mark.parametrize("path", NOTEBOOKS, ids=os.path.basename)
def test_notebook_executes(path, kernel):
    nb = nbformat.read(path, as_version=4)
    nb.cells.insert(0, nbformat.v4.new_code_cell(FRESH))  # nothing of the notebooks before
    client = NotebookClient(nb, km=kernel, timeout=600, kernel_name="python3", resources={"metadata": {"path": HERE}})
    try:
        client.execute()
    finally:
        if client.kc is not None:
            client.kc.stop_channels()
    errors = [o for c in nb.cells if c.cell_type == "code" for o in c.get("outputs", []) if o.output_type == "error"]
    assert not errors


def test_tiny_runs_without_a_folder_are_removed_when_the_process_exits():
    """``study_records(tiny=True)`` without ``out_dir`` runs into ``tiny_runs_dir``: one temporary folder per
    process, there while the process draws from it and removed when it exits (not one left per run)."""
    import subprocess
    import sys
    code = ("import os; from jaxdem.host.studies import tiny_runs_dir; a, b = tiny_runs_dir('x'), tiny_runs_dir('y'); "
            "open(os.path.join(a, 'run.h5'), 'w').write('-'); assert os.path.dirname(a) == os.path.dirname(b); print(a)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300, cwd=HERE)
    assert out.returncode == 0, out.stderr[-2000:]
    made = out.stdout.strip().splitlines()[-1]
    assert os.path.basename(os.path.dirname(made)).startswith("jaxdem_tiny_runs_")
    assert not os.path.exists(os.path.dirname(made))
