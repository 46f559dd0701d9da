"""`afmgen plot` on saved runs of every scenario, and the report's figures: the drawn lines
are the saved arrays in the panel's units, the x limits are the window, the title names
the model file and its short hash, an observer's peaking is zoomed past and annotated,
legends stand off the data, and bad input exits 2 without writing anything."""

import json
from pathlib import Path

import numpy as np
import pytest

import afmgen
from afmgen.errors import SimulationFault
from afmgen.physics.model import initial_state, raster_reference
from afmgen.report import analysis as A
from afmgen.report import figures as F
from afmgen.report import plot as P
from afmgen.modelfile.schema import parse_model
from afmgen.paths import DEFAULT_MODEL
from conftest import OUTPUT_FEEDBACK, SCENARIOS, STATE_FEEDBACK, run_cli

CASCADE = "cascaded-ehgo"  # the observer that peaks (Table 5.2)
T_END = 2e-5  # s: 0.5 us of peaking, then the estimates have converged
WINDOW = (5e-6, 1.5e-5)

# panel -> (array of the .npz, scale to the panel's unit); "error" is checked against Result.e_1
UNITS = {"tip": ("x_t", 1e9), "piezo": ("x_p", 1e9), "u": ("u", 1.0), "force": ("f_ts", 1e9),
         "estimates/xhat_t": ("xhat_t", 1e9), "estimates/vhat_t": ("vhat_t", 1e3), "estimates/xhat_p": ("xhat_p", 1e9),
         "estimates/vhat_p": ("vhat_p", 1e3), "estimates/f_hat": ("f_hat", 1e9), "estimates/sigma_1": ("sigma_1", 1.0)}
TRUE = {"estimates/xhat_t": ("x_t", 1e9), "estimates/vhat_t": ("v_t", 1e3), "estimates/xhat_p": ("x_p", 1e9),
        "estimates/vhat_p": ("v_p", 1e3), "estimates/f_hat": ("f_ts", 1e9)}


@pytest.fixture(scope="module")
def runs(tmp_path_factory, model):
    """{scenario: (Result, .npz path)}: short raster runs of every scenario, as saved by write_npz."""
    folder = tmp_path_factory.mktemp("runs")
    out = {}
    for sc in SCENARIOS:
        res = afmgen.simulate(model, sc, reference="raster", t_end=T_END, record_every=20)
        path = folder / f"{sc}.npz"
        afmgen.write_npz(res, path)
        out[sc] = (res, path)
    return out


def _panel(ax):
    name, _, axis = ax.get_label().partition(":")
    return name, ("x", "y", "z").index(axis) if axis else None


def _check_lines(fig, res, data, mask):
    """Every axes' first line is its panel's array (in the panel's unit) on the window;
    an estimate panel's first line is the true state and its second the estimate."""
    seen = set()
    for ax in fig.axes:
        name, i = _panel(ax)
        seen.add(name)
        col = (lambda a: a[mask, i]) if i is not None else (lambda a: a[mask])
        lines = ax.get_lines()
        if name == "error":
            want = col(res.e_1) * 1e9
        elif name in TRUE:
            key, scale = TRUE[name]
            assert np.array_equal(lines[0].get_ydata(), col(data[key]) * scale), name
            want, lines = col(data[UNITS[name][0]]) * UNITS[name][1], lines[1:]
        elif name == "estimates/sigma_1":
            want, lines = col(data["sigma_1"]), lines[1:]  # after M_p^-1 K_t x_t
        else:
            key, scale = UNITS[name]
            want = col(data[key]) * scale
        assert np.allclose(lines[0].get_ydata(), want, rtol=1e-12, atol=0), (name, i)
        assert np.array_equal(lines[0].get_xdata(), data["t"][mask] * 1e6), name
        assert ax.get_ylabel() and ax.get_xlabel() == "t [µs]", name
    return seen


@pytest.mark.parametrize("scenario", SCENARIOS)
@pytest.mark.parametrize("window", [None, WINDOW])
def test_plot_every_scenario(runs, scenario, window, capsys, model):
    res, path = runs[scenario]
    out = path.with_name(f"{scenario}_{'w' if window else 'all'}.png")
    args = ["plot", path, "--out", out] + (["--window", f"{window[0]},{window[1]}"] if window else [])
    code, stdout, err = run_cli(args, capsys)
    assert code == 0, err
    assert out.is_file() and out.stat().st_size > 10_000 and f"wrote {out}" in stdout
    data = np.load(path)
    t = data["t"]
    lo, hi = window if window else (t[0], t[-1])
    mask = (t >= lo) & (t <= hi)
    fig = P.figure(path, window=window)
    seen = _check_lines(fig, res, data, mask)
    want = {"tip", "piezo", "error", "u", "force"}
    if scenario in OUTPUT_FEEDBACK:
        want |= {"estimates/xhat_t", "estimates/vhat_t", "estimates/xhat_p", "estimates/vhat_p", "estimates/f_hat"}
    assert want <= seen and (scenario in OUTPUT_FEEDBACK or not any(s.startswith("estimates") for s in seen))
    for ax in fig.axes:
        assert ax.get_xlim() == pytest.approx((lo * 1e6, hi * 1e6), rel=1e-12)
    title = fig.get_suptitle()
    assert scenario in title and f"model {model.name} (sha256 {model.sha256[:12]})" in title


def test_default_out_is_next_to_the_run(runs, capsys, tmp_path):
    _, path = runs["pd"]
    run = tmp_path / "pd_run.npz"
    run.write_bytes(path.read_bytes())
    code, _, err = run_cli(["plot", run, "--channels", "tip,u"], capsys)
    assert code == 0, err
    assert (tmp_path / "pd_run.png").is_file()
    fig = P.figure(run, channels=P.parse_channels("u,tip"))
    assert [ax.get_label() for ax in fig.axes] == ["u:x", "u:y", "u:z", "tip:x", "tip:y", "tip:z"]


@pytest.mark.parametrize("scenario", ["pd", CASCADE])
def test_figure_of_a_result_in_memory(runs, scenario):
    """`figure(result)` with what `afmgen.simulate` returns draws the same panels and the
    same lines as `figure` of the .npz that `write_npz` wrote of it."""
    res, path = runs[scenario]
    from_result, from_file = P.figure(res, window=WINDOW), P.figure(path, window=WINDOW)
    assert [ax.get_label() for ax in from_result.axes] == [ax.get_label() for ax in from_file.axes]
    for a, b in zip(from_result.axes, from_file.axes):
        assert len(a.get_lines()) == len(b.get_lines()) > 0
        for la, lb in zip(a.get_lines(), b.get_lines()):
            assert np.array_equal(la.get_xdata(), lb.get_xdata()) and np.array_equal(la.get_ydata(), lb.get_ydata())
    assert from_result.get_suptitle() == from_file.get_suptitle()
    tip_x = next(ax for ax in from_result.axes if ax.get_label() == "tip:x")
    mask = (res.t >= WINDOW[0]) & (res.t <= WINDOW[1])
    assert np.array_equal(tip_x.get_lines()[0].get_ydata(), res.x_t[mask, 0] * 1e9)  # nm
    if scenario == CASCADE:  # the model file is found by name and hash: the sigma_1 panel against M_p^-1 K_t x_t
        assert any(ax.get_label().startswith("estimates/sigma_1") and len(ax.get_lines()) >= 2 for ax in from_result.axes)


def test_figure_of_something_else_is_a_type_error():
    with pytest.raises(TypeError, match=r"^figure: run must be a Result, a Run or the path of an \.npz, got int$"):
        P.figure(42)


def _faulted(model):
    """A tip thrown at the sample (as in test_simulation): jump-to-contact mid-run."""
    x0 = initial_state(model)
    x0[2], x0[5], x0[11] = 1e-9, -5.0, -5.0
    with pytest.raises(SimulationFault) as info:
        afmgen.simulate(model, "nonlinear", t_end=1e-6, dt=1e-12, record_every=50, x0=x0)
    return info.value.result


def test_plot_truncated_run_marks_the_fault(model, tmp_path, capsys):
    res = _faulted(model)
    path = tmp_path / "fault.npz"
    afmgen.write_npz(res, path)
    assert json.loads(str(np.load(path)["meta"]))["truncated"] is True
    code, _, err = run_cli(["plot", path], capsys)
    assert code == 0, err
    assert (tmp_path / "fault.png").is_file()
    t_fault = res.meta["fault"]["t"]
    data = np.load(path)
    fig = P.figure(path)
    _check_lines(fig, res, data, np.ones(len(res.t), bool))
    assert "TRUNCATED" in fig.get_suptitle() and "jump-to-contact" in fig.get_suptitle()
    for ax in fig.axes:  # the fault line, last, at the fault time; the x range goes 3 % beyond it
        assert np.allclose(ax.get_lines()[-1].get_xdata(), t_fault * 1e6)
        assert ax.get_xlim() == pytest.approx((0.0, 1.03 * t_fault * 1e6))
    # a window up to the fault
    win = (res.t[2], t_fault)
    code, _, err = run_cli(["plot", path, "--window", f"{float(win[0])!r},{float(win[1])!r}", "--out", tmp_path / "w.png"], capsys)
    assert code == 0, err
    fig = P.figure(path, window=win)
    assert fig.axes[0].get_xlim() == pytest.approx((win[0] * 1e6, win[1] * 1e6))


def _old_format(src: Path, dst: Path, **meta_changes) -> dict:
    """The run at ``src`` rewritten as an .npz of before x_ref, v_ref, e_1 and
    meta.reference_parameters (unless given in ``meta_changes``)."""
    data = dict(np.load(src))
    for k in ("x_ref", "v_ref", "e_1"):
        data.pop(k, None)
    meta = json.loads(str(data.pop("meta")))
    meta.pop("reference_parameters", None)
    meta.update(meta_changes)
    np.savez(dst, **data, meta=np.array(json.dumps(meta)))
    return data


@pytest.mark.parametrize("keep_parameters", [False, True])
def test_old_npz_without_reference_gets_e_1_recomputed(runs, model, tmp_path, capsys, keep_parameters):
    """From the model file named in meta (found by its sha256 in models/), or from
    meta.reference_parameters when the file has them."""
    res, path = runs["linear"]
    old = tmp_path / "old.npz"
    ras = model.raster
    params = {"amplitude_x": ras.amplitude_x, "line_period": ras.line_period, "line_step_y": ras.line_step_y}
    data = _old_format(path, old, **({"reference_parameters": params} if keep_parameters else {}))
    code, _, err = run_cli(["plot", old], capsys)
    assert code == 0, err
    fig = P.figure(old)
    title = fig.get_suptitle()
    source = "meta.reference_parameters" if keep_parameters else model.name
    assert f"e_1 = x_t - raster reference of {source} (recomputed" in title
    ref = np.column_stack(raster_reference(data["t"], ras.amplitude_x, ras.line_period, ras.line_step_y, np))[:, 0:3]
    err_ax = [ax for ax in fig.axes if ax.get_label() == "error:x"][0]
    assert np.allclose(err_ax.get_lines()[0].get_ydata(), (data["x_t"][:, 0] - ref[:, 0]) * 1e9, rtol=1e-12, atol=1e-15)
    assert np.allclose(err_ax.get_lines()[0].get_ydata(), res.e_1[:, 0] * 1e9, rtol=1e-12, atol=1e-15)
    tip_ax = [ax for ax in fig.axes if ax.get_label() == "tip:x"][0]  # the reference beside x_t
    assert np.allclose(tip_ax.get_lines()[1].get_ydata(), res.x_ref[:, 0] * 1e9, rtol=1e-12, atol=1e-15)


def test_old_npz_of_an_unknown_model_shows_x_t(runs, tmp_path, capsys):
    _, path = runs["linear"]
    old = tmp_path / "custom_run.npz"
    data = _old_format(path, old, model_file="custom.toml", model_sha256="0" * 64)
    code, _, err = run_cli(["plot", old], capsys)
    assert code == 0, err
    fig = P.figure(old)
    assert "e_1 unknown" in fig.get_suptitle() and "x_t shown instead" in fig.get_suptitle()
    assert "model custom.toml (sha256 000000000000)" in fig.get_suptitle()
    ax = [ax for ax in fig.axes if ax.get_label() == "error:z"][0]
    assert np.array_equal(ax.get_lines()[0].get_ydata(), data["x_t"][:, 2] * 1e9) and ax.get_ylabel() == "x_t [nm]"


def test_old_npz_of_a_zero_reference_run(model, tmp_path, capsys):
    res = afmgen.simulate(model, "pd", reference="zero", t_end=1e-5, record_every=20)
    afmgen.write_npz(res, tmp_path / "z.npz")
    data = _old_format(tmp_path / "z.npz", tmp_path / "z_old.npz")
    fig = P.figure(tmp_path / "z_old.npz")
    assert "e_1 = x_t (zero reference" in fig.get_suptitle()
    ax = [ax for ax in fig.axes if ax.get_label() == "error:y"][0]
    assert np.array_equal(ax.get_lines()[0].get_ydata(), data["x_t"][:, 1] * 1e9)


def test_new_npz_uses_the_recorded_e_1(runs, tmp_path):
    res, path = runs["nonlinear"]
    data = dict(np.load(path))
    data.update(x_ref=res.x_ref, v_ref=res.v_ref, e_1=res.e_1 + 1e-12)  # marked, to see which one is drawn
    np.savez(tmp_path / "new.npz", **data)
    fig = P.figure(tmp_path / "new.npz")
    assert "e_1 as recorded" in fig.get_suptitle()
    ax = [ax for ax in fig.axes if ax.get_label() == "error:x"][0]
    assert np.allclose(ax.get_lines()[0].get_ydata(), (res.e_1[:, 0] + 1e-12) * 1e9, rtol=1e-12)


def _converged_range(t_us, true, est, after_us):
    both = np.concatenate([true, est[t_us >= after_us]])
    return float(both.max() - both.min())


def test_plot_zooms_past_the_peaking(runs):
    """The cascade's tip estimate peaks to ~1e11 nm in the first 0.1 µs: each axis shows
    the range of the true state and of the converged estimate, and an annotation holds the
    peak (value and time)."""
    _, path = runs[CASCADE]
    data = np.load(path)
    t_us = data["t"] * 1e6
    fig = P.figure(path, channels=("estimates",))
    for i in range(3):
        ax = [ax for ax in fig.axes if ax.get_label() == f"estimates/xhat_t:{'xyz'[i]}"][0]
        true, est = data["x_t"][:, i] * 1e9, data["xhat_t"][:, i] * 1e9
        rng = _converged_range(t_us, true, est, after_us=5.0)
        lo, hi = ax.get_ylim()
        assert rng <= hi - lo <= 3 * rng, (i, lo, hi, rng)
        assert np.ptp(est) > 1e3 * (hi - lo)  # the peaking is far off this scale
        (ann,) = P.peaking_annotations(ax)
        j = int(np.argmax(np.abs(est - 0.5 * (true.min() + true.max()))))
        assert ann.xy == pytest.approx((t_us[j], est[j]))
        assert f"{est[j]:.3g}" in ann.get_text() and f"t = {t_us[j]:.3g} µs" in ann.get_text()
    # without peaking (state feedback has no estimates; the piezo estimate tracks x_p): no zoom
    ax = [ax for ax in fig.axes if ax.get_label() == "estimates/xhat_p:z"][0]
    assert not P.peaking_annotations(ax)


def test_peaking_is_left_alone_when_the_estimate_never_settles():
    t = np.linspace(0, 1, 200)
    assert P.peaking(t, np.sin(t), np.sin(t)) is None
    assert P.peaking(t, np.zeros_like(t), 1e6 * t) is None  # drifting away: that is the data
    est = np.where(t < 0.05, -1e6, 0.01 * np.cos(t))
    p = P.peaking(t, 0.01 * np.cos(t), est)
    assert p is not None and p.y == -1e6 and p.ylim[1] - p.ylim[0] < 0.1


@pytest.fixture(scope="module")
def drawn(runs, model, tmp_path_factory):
    """The report's figures of the cascade's run and of a custom model, as Figures."""
    figs = {}
    orig = F._save

    def keep(fig, path):
        figs[Path(path).name] = fig
        return orig(fig, path)

    out = tmp_path_factory.mktemp("figures")
    mp = pytest.MonkeyPatch()
    mp.setattr(F, "_save", keep)
    try:
        sc = CASCADE
        files = F.scenario_groups(model, runs[sc][0], out)
        custom = parse_model(DEFAULT_MODEL.read_text() + "\n# a custom model: the same values, another file\n", "custom.toml")
        F.scenario_groups(custom, runs["nonlinear"][0], tmp_path_factory.mktemp("custom"))
        F.comparison_figure({s: runs[s][0] for s in STATE_FEEDBACK}, out, model=model)
        runs_ = [A.Run(f"{c}|{eps}", model, c, T_END) for c in ("linear", "nonlinear") for eps in (0.1, 0.05)]
        sweep = {"runs": runs_, "results": {r.label: (runs[r.scenario][0], None) for r in runs_}}
        F.epsilon_figure(sweep, "nonlinear", out, model=model)
        grid = {(c, h, lat): ("converged" if h > -1.0 else "contact") for c in ("linear", "nonlinear")
                for h in (-1.45, -1.0, 3.0) for lat in (0.0, 300.0)}
        F.roa_figure({"heights_nm": [-1.45, -1.0, 3.0], "laterals_nm": [0.0, 300.0], "grid": grid}, out, 1.7019, model=model)
    finally:
        mp.undo()
    return sc, files, figs, custom


def test_report_figures_zoom_past_the_peaking(drawn, runs):
    sc, files, figs, _ = drawn
    assert all(p.is_file() for p in files)
    fig = figs[f"{sc}_tip_estimate.png"]
    res = runs[sc][0]
    t_us = res.t * 1e6
    xhat = res.arrays()["xhat_t"] * 1e9
    for i, ax in enumerate(fig.axes):
        true, est = res.x_t[:, i] * 1e9, xhat[:, i]
        assert np.array_equal(ax.get_lines()[0].get_ydata(), true) and np.array_equal(ax.get_lines()[1].get_ydata(), est)
        rng = _converged_range(t_us, true, est, after_us=5.0)
        lo, hi = ax.get_ylim()
        assert rng <= hi - lo <= 3 * rng
        (ann,) = P.peaking_annotations(ax)
        assert ann.xy[1] == est[np.argmax(np.abs(est - 0.5 * (true.min() + true.max())))]
    force = figs[f"{sc}_force.png"].axes[0]  # f^ peaks too
    f_ts, f_hat = res.f_ts * 1e9, res.arrays()["f_hat"] * 1e9
    lo, hi = force.get_ylim()
    assert P.peaking_annotations(force) and hi - lo <= 3 * _converged_range(t_us, f_ts, f_hat, after_us=5.0) and lo > f_hat.min() / 1e3


def _legend_clear_of_axes(fig, legend):
    fig.canvas.draw()
    box = legend.get_window_extent()
    for ax in fig.axes:
        a = ax.get_window_extent()
        assert box.x0 >= a.x1 - 1 or box.x1 <= a.x0 + 1 or box.y0 >= a.y1 - 1 or box.y1 <= a.y0 + 1, (box, a)


def test_every_report_figure_is_labelled_tagged_and_its_legends_are_off_the_data(drawn, model):
    _, _, figs, custom = drawn
    thesis_tag = f"model {model.name} (sha256 {model.sha256[:12]})"
    custom_tag = f"model custom.toml (sha256 {custom.sha256[:12]})"
    assert custom.sha256 != model.sha256
    for name, fig in figs.items():
        text = fig.get_suptitle() + " ".join(ax.get_title() for ax in fig.axes)
        if name.startswith("nonlinear_"):  # drawn for the custom model
            assert custom_tag in text and thesis_tag not in text, name
        else:
            assert thesis_tag in text, name
        for ax in fig.axes:
            assert ax.get_xlabel() and ax.get_ylabel(), (name, ax.get_title())
            if ax.get_legend() is not None:
                _legend_clear_of_axes(fig, ax.get_legend())
        for leg in fig.legends:
            _legend_clear_of_axes(fig, leg)
        assert any(ax.get_legend() is not None for ax in fig.axes) or fig.legends, name


def test_verify_figure_ticks_do_not_crowd_zero():
    """The symlog threshold is a power of ten, so no tick falls inside the linear range but
    0, and no two neighbouring ticks, 0 and its neighbours included, are closer than a
    decade on screen (before: threshold ~3 for the A.6 figure, ticks at 0 and
    +-10^0 a third of a decade apart)."""
    from matplotlib.figure import Figure

    from afmgen.verify.check import _symlog_axis

    for top in (3.1e6, 1.0, 2.5e-3, 7e12):
        ax = Figure().subplots()
        ax.plot([0, 1], [-top * 10, top * 10])
        lin = _symlog_axis(ax, np.array([-top, 0.5 * top]))
        assert np.log10(lin) == round(np.log10(lin)) and lin <= top * 1e-5
        ticks = [v for v in ax.get_yticks() if ax.get_ylim()[0] <= v <= ax.get_ylim()[1]]
        screen = np.diff(ax.transData.transform([(0, v) for v in ticks])[:, 1])
        assert 0.0 in ticks and not [v for v in ticks if 0 < abs(v) < lin], (top, ticks)
        decade = np.diff(ax.transData.transform([(0, 10 * lin), (0, 100 * lin)])[:, 1])[0]
        assert screen.min() >= 0.99 * decade, (top, ticks)  # no two ticks closer than a decade on screen


BAD = [
    (["plot", "missing.npz"], "afmgen: run: 'missing.npz' does not exist"),
    (["plot", "text.npz"], "afmgen: run: 'text.npz' is not an .npz file"),
    (["plot", "one.npy"], "afmgen: run: 'one.npy' is not an .npz file (it holds a single .npy array)"),
    (["plot", "nometa.npz"], "afmgen: run: 'nometa.npz' has no 'meta' array (not a run written by afmgen)"),
    (["plot", "empty.npz"], "afmgen: run: 'empty.npz' has no recorded rows (the run faulted at t = 0 s: jump-to-contact"),
    (["plot", "run.npz", "--window", "1,2"], "afmgen: --window: must lie within the run, [0, 2e-05] s, got 1,2"),
    (["plot", "run.npz", "--window=-1e-6,1e-6"], "afmgen: --window: must lie within the run, [0, 2e-05] s, got -1e-06,1e-06"),
    (["plot", "run.npz", "--window", "1e-5,5e-6"], "afmgen: --window: T0 must be < T1, got '1e-5,5e-6'"),
    (["plot", "run.npz", "--window", "1e-5,1e-5"], "afmgen: --window: T0 must be < T1, got '1e-5,1e-5'"),
    (["plot", "run.npz", "--window", "soon"], "afmgen: --window: must be T0,T1 (two numbers, seconds), got 'soon'"),
    (["plot", "run.npz", "--window", "1.001e-5,1.0011e-5"], "afmgen: --window: [1.001e-05, 1.0011e-05] s holds 0 recorded row(s), needs 2"),
    (["plot", "run.npz", "--channels", "tip,speed"],
     "afmgen: --channels: each must be one of tip, piezo, error, u, force, estimates, got 'speed'"),
    (["plot", "run.npz", "--channels", "estimates"], "afmgen: --channels: estimates: the run (pd) has no observer estimates"),
    (["plot", "run.npz", "--out", "run.jpg"], "afmgen: --out: must end in .png, .pdf, .svg, got 'run.jpg'"),
    (["plot", "run.npz", "--out", "no/such/run.png"], "afmgen: --out: folder 'no/such' does not exist"),
    (["plot"], "the following arguments are required: RUN.npz"),
    (["figures", "--scenario", "hover"],
     "afmgen: --scenario: must be one of linear, nonlinear, pd, combined-hgo, cascaded-ehgo, got 'hover'"),
]


@pytest.mark.parametrize("args,message", BAD)
def test_plot_bad_input_exit_2_writes_nothing(args, message, runs, model, tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "run.npz").write_bytes(runs["pd"][1].read_bytes())
    (tmp_path / "text.npz").write_text("not a zip\n")
    np.save(tmp_path / "one.npy", np.zeros(3))
    np.savez(tmp_path / "nometa.npz", t=np.zeros(2))
    x0 = initial_state(model)
    x0[2] = -1.6e-9  # inside the contact gap: refused before the first step, no rows
    with pytest.raises(SimulationFault) as info:
        afmgen.simulate(model, "nonlinear", t_end=1e-5, dt=1e-11, record_every=10, x0=x0)
    afmgen.write_npz(info.value.result, tmp_path / "empty.npz")
    before = sorted(p.name for p in tmp_path.iterdir())
    code, _, err = run_cli(args, capsys)
    assert code == 2, err
    assert message in err, err
    assert len(err.strip().splitlines()) == 1 and "Traceback" not in err
    assert sorted(p.name for p in tmp_path.iterdir()) == before  # nothing written


def test_figures_draws_only_the_asked_scenarios(tmp_path, capsys, monkeypatch):
    from afmgen.run import runtime

    full = runtime.simulate
    monkeypatch.setattr(runtime, "simulate", lambda model, sc, **kw: full(model, sc, **{**kw, "t_end": 1e-5, "record_every": 50}))
    out = tmp_path / "figs"
    code, stdout, err = run_cli(["figures", "--scenario", "pd", "--scenario", "linear", "--scenario", "pd", "--out", out], capsys)
    assert code == 0, err
    names = sorted(p.name for p in out.iterdir())
    assert names and all(n.startswith(("pd_", "linear_")) for n in names)
    assert stdout.splitlines()[0].startswith("pd: ") and stdout.splitlines()[1].startswith("linear: ") and len(stdout.splitlines()) == 2
