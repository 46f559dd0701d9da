"""Figures of chapters 3-5 from afmgen's runs (matplotlib, PNG; nm, µs, nN, V).

One multi-panel PNG per group and scenario: the groups of Figs. 3.1-3.10 / 4.1-4.10 /
5.1-5.11 / 5.13-5.24 (positions, velocities, z_1, z_2, errors, control, force, and for
output feedback the estimates and sigmas), plus the sweeps (Figs. 3.11, 4.11, 4.12) and
the region of attraction.

Every title names the model file and its short sha256; legends stand beside the axes,
off the data; an estimate that peaks (the observers' start-up transient) gets its axis
zoomed to the data after the peaking, with the peak's value and time written under the
axis (afmgen.report.plot.show_peaking).
"""

from __future__ import annotations

import re
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import numpy as np  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402

from afmgen.report.analysis import sp_coordinates  # noqa: E402
from afmgen.report.plot import legend_outside, model_tag, show_peaking  # noqa: E402
from afmgen.modelfile.types import ModelFile  # noqa: E402
from afmgen.physics.model import axes_from_model  # noqa: E402
from afmgen.run.runtime import Result  # noqa: E402

AXES = ("x", "y", "z")
US = 1e6  # s -> µs
DPI = 110


def _save(fig: Figure, path: Path) -> Path:
    """Every figure leaves through here (tests wrap it to read the figures drawn)."""
    fig.savefig(path, dpi=DPI)
    return path


def _tag(model: ModelFile | None = None, meta: dict | None = None) -> str:
    """The model tag of a figure: from the model, else from a run's meta."""
    if model is not None:
        return model_tag(model.name, model.sha256)
    if meta:
        return model_tag(meta.get("model_file"), meta.get("model_sha256"))
    return model_tag(None, None)


def _three_panels(title: str, ylabel: str, curves: list[tuple[str, np.ndarray, np.ndarray, dict]], path: Path,
                  tag: str = "", zoom: tuple[int, int, str] | None = None) -> Path:
    """x, y, z side by side. ``zoom = (true curve, estimate curve, unit)``: zoom each axis
    past the estimate's peaking (if it peaks)."""
    fig = Figure(figsize=(14, 4.0), layout="constrained")
    axs = fig.subplots(1, 3)
    for i, ax in enumerate(axs):
        for label, t, y, style in curves:
            ax.plot(t * US, y[:, i] if y.ndim == 2 else y, label=label, **style)
        if zoom is not None:
            _, _, yt, _ = curves[zoom[0]]
            label, te, ye, _ = curves[zoom[1]]
            show_peaking(ax, te * US, yt[:, i] if yt.ndim == 2 else yt, ye[:, i] if ye.ndim == 2 else ye, label, zoom[2],
                         color="tab:orange")
        ax.set_title(f"{AXES[i]} axis")
        ax.set_xlabel("t [µs]")
        ax.set_ylabel(ylabel)
        ax.grid(alpha=0.3)
    legend_outside(axs[-1])
    fig.suptitle(f"{title}\n{tag}" if tag else title)
    return _save(fig, path)


def _one_panel(title, xlabel, ylabel, curves, path, logy=False, tag: str = "", zoom: tuple[int, int, str] | None = None):
    fig = Figure(figsize=(8.5, 4.2), layout="constrained")
    ax = fig.subplots()
    for label, x, y, style in curves:
        ax.plot(x, y, label=label, **style)
    if logy:
        ax.set_yscale("log")
    if zoom is not None:
        show_peaking(ax, curves[zoom[1]][1], curves[zoom[0]][2], curves[zoom[1]][2], curves[zoom[1]][0], zoom[2], color="tab:orange")
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.set_title(f"{title}\n{tag}" if tag else title, fontsize=10)
    ax.grid(alpha=0.3)
    legend_outside(ax)
    return _save(fig, path)


def scenario_groups(model: ModelFile, res: Result, out: Path) -> list[Path]:
    """The per-scenario figure groups; returns the files written."""
    sc = res.meta["scenario"]
    tag = _tag(model)
    t = res.t
    e, z = sp_coordinates(model, res)
    ref = res.ref
    solid, dashed = {}, {"linestyle": "--"}
    files = [
        _three_panels(f"{sc}: tip position x_1t (cf. Figs. 3.1/4.1/5.1)", "x_1t [nm]",
                      [("x_1t", t, res.x_t * 1e9, solid), ("reference x_1*", t, ref[:, 0:3] * 1e9, dashed)], out / f"{sc}_tip_position.png",
                      tag),
        _three_panels(f"{sc}: tip velocity x_2t (cf. Figs. 3.2/4.2)", "x_2t [mm/s]",
                      [("x_2t", t, res.v_t * 1e3, solid), ("reference x_2*", t, ref[:, 3:6] * 1e3, dashed)], out / f"{sc}_tip_velocity.png",
                      tag),
        _three_panels(f"{sc}: piezotube position x_1p (cf. Figs. 3.3/4.3)", "x_1p [nm]",
                      [("x_1p", t, res.x_p * 1e9, solid)], out / f"{sc}_piezo_position.png", tag),
        _three_panels(f"{sc}: piezotube velocity x_2p (cf. Figs. 3.4/4.4)", "x_2p [mm/s]",
                      [("x_2p", t, res.v_p * 1e3, solid)], out / f"{sc}_piezo_velocity.png", tag),
        _three_panels(f"{sc}: vibration force z_1 (cf. Figs. 3.5/4.5)", "z_1 [nN]", [("z_1", t, z[:, 0:3] * 1e9, solid)], out / f"{sc}_z1.png",
                      tag),
        _three_panels(f"{sc}: scaled vibration rate z_2 (cf. Figs. 3.6/4.6)", "z_2 [nN/µs]", [("z_2", t, z[:, 3:6] * 1e9 / US, solid)],
                      out / f"{sc}_z2.png", tag),
        _three_panels(f"{sc}: tip position error e_1 (cf. Figs. 3.7/4.7)", "e_1 [nm]", [("e_1", t, e[:, 0:3] * 1e9, solid)], out / f"{sc}_e1.png",
                      tag),
        _three_panels(f"{sc}: tip velocity error e_2 (cf. Figs. 3.8/4.8)", "e_2 [mm/s]", [("e_2", t, e[:, 3:6] * 1e3, solid)],
                      out / f"{sc}_e2.png", tag),
        _three_panels(f"{sc}: control effort u (cf. Figs. 3.9/4.9)", "u [V]", [("u", t, res.u, solid)], out / f"{sc}_u.png", tag),
    ]
    force = [("f_ts (2.4)", t * US, res.f_ts * 1e9, solid)]
    force_zoom = None
    if res.meta.get("observer"):
        a = res.arrays()
        force.append(("f^ = M_t sigma^ (observer)", t * US, a["f_hat"] * 1e9, dashed))
        force_zoom = (0, 1, "nN")
        files.append(_three_panels(f"{sc}: tip position and its estimate (cf. Figs. 5.1/5.13)", "x_1t, x^_1t [nm]",
                                   [("x_1t", t, res.x_t * 1e9, solid), ("x^_1t", t, a["xhat_t"] * 1e9, dashed)], out / f"{sc}_tip_estimate.png",
                                   tag, zoom=(0, 1, "nm")))
        files.append(_three_panels(f"{sc}: tip velocity and its estimate (cf. Figs. 5.2/5.14)", "x_2t, x^_2t [mm/s]",
                                   [("x_2t", t, res.v_t * 1e3, solid), ("x^_2t", t, a["vhat_t"] * 1e3, dashed)],
                                   out / f"{sc}_tip_velocity_estimate.png", tag, zoom=(0, 1, "mm/s")))
        files.append(_three_panels(f"{sc}: piezotube position and its estimate (cf. Figs. 5.3/5.15)", "x_1p, x^_1p [nm]",
                                   [("x_1p", t, res.x_p * 1e9, solid), ("x^_1p", t, a["xhat_p"] * 1e9, dashed)], out / f"{sc}_piezo_estimate.png",
                                   tag, zoom=(0, 1, "nm")))
        files.append(_three_panels(f"{sc}: piezotube velocity and its estimate (cf. Figs. 5.4/5.16)", "x_2p, x^_2p [mm/s]",
                                   [("x_2p", t, res.v_p * 1e3, solid), ("x^_2p", t, a["vhat_p"] * 1e3, dashed)],
                                   out / f"{sc}_piezo_velocity_estimate.png", tag, zoom=(0, 1, "mm/s")))
        if "sigma_1" in a:
            axes_ = axes_from_model(model.plant)[0]
            k = np.array([ax.k_t / ax.m_p for ax in axes_])  # M_p^-1 K_t per axis
            files.append(_three_panels(f"{sc}: virtual output sigma_1 (cf. Fig. 5.23)", "sigma_1 [m/s^2]",
                                       [("M_p^-1 K_t x_1t", t, k * res.x_t, solid), ("sigma^_1", t, a["sigma_1"], dashed)],
                                       out / f"{sc}_sigma1.png", tag, zoom=(0, 1, "m/s^2")))
    files.append(_one_panel(f"{sc}: interaction force (cf. Figs. 3.10/4.10/5.11/5.24)", "t [µs]", "f_ts [nN]", force, out / f"{sc}_force.png",
                            tag=tag, zoom=force_zoom))
    return files


def _sweep_tag(sweep: dict, model: ModelFile | None) -> str:
    """The sweep's runs are variants of one model ("thesis.toml [eps=..]"): name the base."""
    if model is not None:
        return _tag(model) + ", ε and z_1,0 changed"
    names = {re.sub(r" \[.*\]$", "", r.model.name) for r in sweep["runs"]}
    return f"variants of model {', '.join(sorted(names))}" if names else _tag()


def epsilon_figure(sweep: dict, controller: str, out: Path, model: ModelFile | None = None) -> Path:
    curves = []
    for r in sweep["runs"]:
        c, eps = r.label.split("|")
        res, err = sweep["results"][r.label]
        if c == controller and res is not None and err is None:
            curves.append((f"eps = {float(eps):g}", res.t * US, res.e1[:, 2] * 1e9, {}))
    fig = "3.11" if controller == "linear" else "4.11"
    return _one_panel(f"{controller} near-optimal control across eps, z_1,0 = 0 (cf. Fig. {fig})", "t [µs]",
                      "z-axis tip error e_1z [nm]", curves, out / f"epsilon_sweep_{controller}.png", tag=_sweep_tag(sweep, model))


def comparison_figure(results: dict[str, Result], out: Path, model: ModelFile | None = None) -> Path:
    curves = [(name, r.t, r.x_t * 1e9, {}) for name, r in results.items()]
    meta = next(iter(results.values())).meta if results else None
    return _three_panels("linear vs nonlinear vs PD: tip position (cf. Fig. 4.12)", "x_1t [nm]", curves, out / "controller_comparison.png",
                         _tag(model, meta))


def roa_figure(roa: dict, out: Path, z_b_nm: float, model: ModelFile | None = None) -> Path:
    heights, lats = roa["heights_nm"], roa["laterals_nm"]
    controllers = roa.get("controllers", ("linear", "nonlinear"))  # the report leaves out a refused one
    fig = Figure(figsize=(6.5 * len(controllers), 4.4), layout="constrained")
    axs = np.atleast_1d(fig.subplots(1, len(controllers), sharey=True))
    colors = {"converged": "tab:green", "contact": "tab:red", "diverged": "tab:purple", "not converged": "tab:orange", "failed": "k"}
    handles = {}
    for ax, c in zip(axs, controllers):
        for outcome, col in colors.items():
            pts = [(lat, h) for h in heights for lat in lats if roa["grid"][(c, float(h), float(lat))] == outcome]
            if pts:
                xs, ys = zip(*pts)
                handles[outcome] = ax.scatter([max(x, 0.1) for x in xs], [z_b_nm + y for y in ys], c=col, label=outcome, s=40)
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_xlabel("initial lateral offset x_tx,0 [nm] (0 drawn at 0.1)")
        ax.set_ylabel("initial tip-sample gap z_b + x_tz,0 [nm]")
        ax.yaxis.set_tick_params(labelleft=True)
        ax.set_title(f"{c} control from Table 3.2, start varied")
        ax.grid(alpha=0.3, which="both")
    order = [o for o in colors if o in handles]
    fig.legend([handles[o] for o in order], order, loc="outside right upper", fontsize=8, title="outcome", title_fontsize=8)
    fig.suptitle(f"region of attraction: {' vs '.join(controllers)} control\n{_tag(model)}")
    return _save(fig, out / "region_of_attraction.png")


def instrument_figure(views: list[dict], out: Path, model: ModelFile | None = None) -> Path:
    """Tip error e_1 on x (fast scan axis) and z (height) of the instrument views."""
    fig = Figure(figsize=(9, 6))
    axes = fig.subplots(2, 1, sharex=True)
    for v in views:
        r = v["result"]
        if r is None or not len(r.t):
            continue
        for ax, i in zip(axes, (0, 2)):
            ax.plot(r.t * 1e3, r.e_1[:, i] * 1e9, lw=0.8, label=v["label"])
    axes[0].set_ylabel("e_1 x [nm]")
    axes[1].set_ylabel("e_1 z [nm]")
    axes[1].set_xlabel("t [ms]")
    axes[0].set_title("what the instrument sees: nonlinear raster run, ideal vs amplifier vs sampled firmware")
    for ax in axes:
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=7, loc="upper right")
    fig.text(0.99, 0.005, _tag(model), ha="right", va="bottom", fontsize=6, color="0.4")
    return _save(fig, out / "instrument.png")
