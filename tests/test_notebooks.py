"""Every notebook in notebooks/ runs top to bottom at a reduced sample size."""

from pathlib import Path

import nbformat
import pytest
from jupyter_client.manager import KernelManager
from nbclient import NotebookClient

NOTEBOOKS = sorted((Path(__file__).parent.parent / "notebooks").glob("*.ipynb"))


@pytest.fixture(scope="module")
def kernel(tmp_path_factory):
    """One kernel for the notebooks of this module: its start, the imports and the compilations the
    notebooks share are paid once. Each notebook starts from an empty namespace (``%reset -f``), so
    a name it uses without defining it still fails."""
    with pytest.MonkeyPatch.context() as env:
        env.setenv("NANOSAT_JAX_NOTEBOOK_N", "2000")
        # The kernel must keep its inline backend (figures become outputs): no Agg from the CI env.
        env.delenv("MPLBACKEND", raising=False)
        km = KernelManager(kernel_name="python3")
        km.start_kernel(cwd=str(tmp_path_factory.mktemp("notebooks")))
    yield km
    km.shutdown_kernel(now=True)


@pytest.mark.slow
@pytest.mark.parametrize("path", NOTEBOOKS, ids=[p.stem for p in NOTEBOOKS])
def test_notebook_executes(path, tmp_path, kernel):
    nb = nbformat.read(path, as_version=4)
    nb.cells.insert(0, nbformat.v4.new_code_cell(f"%reset -f\n%cd {tmp_path}"))
    NotebookClient(nb, timeout=600, km=kernel).execute()
    images = sum("image/png" in out.get("data", {}) for cell in nb.cells if cell.cell_type == "code" for out in cell.get("outputs", []))
    assert images >= 1, f"{path.name} produced no figure"
