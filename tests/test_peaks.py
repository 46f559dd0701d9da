"""Peaks of a run are taken by the C loop over every step, not from the recorded rows:
peak |e_1|, |u|, |f_ts| and the saturated step counts do not depend on record_every
(nor on the chunking of a long run), and equal what a run recording every step shows in
its rows."""

import numpy as np
import pytest

from conftest import OUTPUT_FEEDBACK, STATE_FEEDBACK

PEAKS = ("peak_abs_e1", "peak_abs_u", "peak_abs_f_ts", "saturated_steps")


def _from_rows(r):
    """The peaks of a record_every=1 run from its rows (every step is a row)."""
    assert r.meta["record_every"] == 1 and len(r.t) == r.steps + 1
    bound = np.asarray(r.meta["u_max"]) if r.meta["observer"] else np.full(3, np.inf)
    return {"peak_abs_e1": np.max(np.abs(r.e_1), axis=0).tolist(), "peak_abs_u": np.max(np.abs(r.u), axis=0).tolist(),
            "peak_abs_f_ts": float(np.max(np.abs(r.f_ts))),
            "saturated_steps": np.sum(np.abs(r.u) == bound, axis=0).tolist()}


def _runs(model, scenario, t_end, ks):
    from afmgen.run.runtime import simulate

    fixed = model.scenarios[scenario].fixed_integrator  # fixed steps: the same steps whatever record_every
    return {k: simulate(model, scenario, reference="raster", t_end=t_end, record_every=k, integrator=fixed) for k in ks}


@pytest.fixture(scope="module")
def linear(model):
    return _runs(model, "linear", 2e-3, (1, 500, 1000))


@pytest.fixture(scope="module")
def observer(model):
    return _runs(model, OUTPUT_FEEDBACK[0], 2e-5, (1, 7, 500))


@pytest.mark.parametrize("which", ["linear", "observer"])
def test_peaks_do_not_depend_on_record_every(which, request):
    runs = request.getfixturevalue(which)
    ks = sorted(runs)
    want = _from_rows(runs[1])
    for k in ks:
        meta = runs[k].meta
        for key in PEAKS:
            assert meta[key] == want[key], f"record_every={k}: {key} {meta[key]} != {want[key]}"
        n = meta["steps"] + 1
        assert meta["saturated_fraction"] == [c / n for c in want["saturated_steps"]]
    # the thinned rows miss the peak the loop keeps (the problem this fixes)
    assert np.max(np.abs(runs[ks[-1]].u[:, 0])) <= runs[ks[-1]].meta["peak_abs_u"][0]


def test_linear_raster_peak_is_the_one_of_every_step(linear):
    """The x peak of the raster run falls between recorded rows at the default decimation:
    the thinned rows show less, the meta the peak of every step."""
    rows_500 = np.max(np.abs(linear[500].u[:, 0]))
    assert rows_500 < linear[500].meta["peak_abs_u"][0] == pytest.approx(1.349, abs=1e-3)
    assert linear[1].meta["saturated_steps"] == [0, 0, 0]


def test_observer_saturates_and_counts_its_steps(observer, model):
    """The high-gain observer's peaking drives the law into the bound: the counts are
    positive, and exactly the rows with |u| at u_max of the every-step run."""
    r = observer[1]
    assert all(c > 0 for c in r.meta["saturated_steps"])
    assert r.meta["peak_abs_u"] == r.meta["u_max"]  # clipped, so the peak is the bound


def test_chunking_keeps_peaks_and_counts(model, monkeypatch):
    """A run cut into many chunks (each chunk's start point is the previous chunk's last)
    gives the same maxima and counts as one call."""
    from afmgen.run import runtime

    fixed = model.scenarios[OUTPUT_FEEDBACK[0]].fixed_integrator
    one = runtime.simulate(model, OUTPUT_FEEDBACK[0], reference="raster", t_end=2e-5, record_every=7, integrator=fixed)
    monkeypatch.setattr(runtime, "CHUNK_STEPS", 70)
    many = runtime.simulate(model, OUTPUT_FEEDBACK[0], reference="raster", t_end=2e-5, record_every=7, integrator=fixed)
    for key in (*PEAKS, "saturated_fraction"):
        assert many.meta[key] == one.meta[key], key
    assert np.array_equal(many.u, one.u)


def test_saturation_bound_is_the_peak_of_every_step(model):
    """u_max = margin times the peak |u| over every step of the state-feedback source run."""
    from afmgen.run.runtime import saturation_bound, simulate

    sec = model.output_feedback
    assert sec.saturation_source in STATE_FEEDBACK
    for reference in ("zero", "raster"):
        src = simulate(model, sec.saturation_source, reference=reference)
        assert np.array_equal(saturation_bound(model, reference), sec.saturation_margin * np.array(src.meta["peak_abs_u"]))
        assert np.all(np.max(np.abs(src.u), axis=0) <= src.meta["peak_abs_u"])


def test_wrapper_returns_the_peaks(model):
    """The ctypes wrapper hands the loop's peaks back; the loop accepts no peaks (NULL) in C
    only together with no counts, which the wrapper never passes."""
    from afmgen.run.runtime import reference_parameters, simulator

    sim, _ = simulator(model, "linear")
    p = reference_parameters(model, "raster")
    out = sim.run(sim.x0, 0, 1e-9, 2000, 1000, "rk4", p)
    every = sim.run(sim.x0, 0, 1e-9, 2000, 1, "rk4", p)
    assert out["status"] == 0 and np.array_equal(out["peak_abs_u"], np.max(np.abs(every["u"]), axis=0))
    assert out["peak_abs_f_ts"] == np.max(np.abs(every["f_ts"]))
    assert out["saturated_steps"].tolist() == [0, 0, 0]
