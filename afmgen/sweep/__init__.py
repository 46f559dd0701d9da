"""Stage after ``run``: parameter sweeps (``afmgen sweep``, docs/sweep.md).

``load_sweep`` / ``parse_sweep`` validate a sweep file (``spec``); ``run_sweep`` runs it
on the local cores or a Dask cluster (``engine``, the tasks in ``worker``), writing an
xarray dataset to a zarr store as runs finish (``store``); ``load`` reads it back, and
``afmgen.sweep.plot`` draws the standard views. It imports the stages before it
(spec, physics, design, run); ``report`` and ``tools`` import it.
"""

from afmgen.sweep.engine import run_sweep
from afmgen.sweep.spec import load_sweep, parse_sweep
from afmgen.sweep.store import load

__all__ = ["load", "load_sweep", "parse_sweep", "run_sweep"]
