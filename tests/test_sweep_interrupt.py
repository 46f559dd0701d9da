"""afmgen sweep and Ctrl-C: the command, in its own process group as in a terminal, stops
within 2 s of SIGINT with one line and exit code 130, keeps every finished run, leaves no
process behind, and ``--resume`` completes a dataset identical to an uninterrupted one.
The store carries consolidated metadata, so ``xarray.open_zarr`` opens it without a
warning, during a sweep and after it."""

import os
import re
import signal
import subprocess
import sys
import time
import warnings

import numpy as np
import pytest
import xarray as xr
import zarr

from conftest import ROOT, run_cli

from afmgen.sweep import load, load_sweep, run_sweep

# 12 runs of 2 ms with a fixed step: each run is one C call of about 0.3-0.8 s, so when
# the signal comes the workers are inside one (they cannot leave it before it returns).
SWEEP = """
scenarios = ["nonlinear"]
[run]
t_end = 2e-3
integrator = "rk4"
[parameters.height]
key = "initial.x_t.z"
range = { start = 1e-9, stop = 3e-9, num = 12 }
"""
STOP_S = 2.0  # s: the acceptance, from SIGINT to the command's exit
LINE = re.compile(r"afmgen: interrupted: (\d+) of 12 runs stored in .*sweep\.zarr; complete it with --resume\n")


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """The sweep file and its uninterrupted dataset (folder, dataset)."""
    base = tmp_path_factory.mktemp("interrupt")
    f = base / "stop.toml"
    f.write_text(SWEEP)
    run_sweep(load_sweep(f), base / "ref", workers=2)
    return f, base / "ref", load(base / "ref")


def _stored(folder) -> int:
    """Runs stored so far in the store of a running sweep (0 before it exists)."""
    if not (folder / "sweep.zarr" / "done" / ".zarray").is_file():
        return 0
    return int(np.asarray(zarr.open_group(str(folder / "sweep.zarr"), mode="r")["done"][...]).sum())


def _group_alive(pgid: int) -> bool:
    try:
        os.killpg(pgid, 0)
    except ProcessLookupError:
        return False
    return True


def test_ctrl_c_stops_at_once_and_resume_completes(reference, tmp_path, capsys):
    f, _, ref = reference
    out = tmp_path / "cut"
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")]))
    proc = subprocess.Popen([sys.executable, "-m", "afmgen.cli", "sweep", str(f), "--out", str(out), "--workers", "2"],
                            cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            start_new_session=True)  # its own process group, as a terminal's foreground job
    try:
        deadline = time.monotonic() + 300
        while (seen := _stored(out)) == 0:
            assert proc.poll() is None, proc.communicate()
            assert time.monotonic() < deadline, "no run was stored within 300 s"
            time.sleep(0.02)
        t0 = time.monotonic()
        os.killpg(proc.pid, signal.SIGINT)  # Ctrl-C: the driver and every worker get it
        stdout, stderr = proc.communicate(timeout=60)
        stop = time.monotonic() - t0
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    assert proc.returncode == 130, stderr
    assert stop < STOP_S, f"stopped {stop:.2f} s after SIGINT"
    assert stderr.count("\n") == 1 and stderr.count("interrupted") == 1 and LINE.fullmatch(stderr), stderr
    assert stdout == ""
    n = int(LINE.fullmatch(stderr).group(1))
    assert seen <= n < 12  # every run stored before the signal is kept; the sweep was not done
    # the workers and the fork server are gone with the command
    end = time.monotonic() + 5
    while _group_alive(proc.pid) and time.monotonic() < end:
        time.sleep(0.05)
    assert not _group_alive(proc.pid)
    part = load(out)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # the consolidated metadata holds for a partial store too
        assert xr.open_zarr(out / "sweep.zarr").load().identical(part)
    done = part["done"].values
    assert int(done.sum()) == n
    assert np.array_equal(part["peak_abs_e1"].values[done], ref["peak_abs_e1"].values[done])
    assert "not-run" in (out / "sweep.csv").read_text()
    code, printed, err = run_cli(["sweep", f, "--out", out, "--resume", "--workers", "2"], capsys)
    assert code == 0, err
    assert f"12 runs ({12 - n} now, {n} stored before)" in printed
    assert load(out).identical(ref)


def test_open_zarr_reads_the_store_without_a_warning(reference):
    _, folder, ref = reference
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # a warning fails the test
        ds = xr.open_zarr(folder / "sweep.zarr").load()
    assert ds.identical(ref)
    assert "peak_abs_e1" in zarr.open_consolidated(str(folder / "sweep.zarr"), zarr_format=2)
