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
    km.shutdown_kernel(now=True)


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
