"""Imaging: raster frames of a scenario over a sample (afmgen scan). Checked against the
sample itself (flat, step height, lattice period), the closed form of the force
equilibrium z_b = (R_H / (30 A_H))^(1/6), the closed form of a sphere's dilation of a
step, and Gwyddion files read back through gwyfile and a .gsf written by hand."""

import math

import gwyfile
import numpy as np
import pytest
from conftest import run_cli

from afmgen.design.description import describe
from afmgen.errors import InputError
from afmgen.imaging import build, scan
from afmgen.imaging.dilation import dilate, footprint_radius
from afmgen.imaging.export import write
from afmgen.imaging.gwyddion import read_gsf
from afmgen.imaging.samples import from_height
from afmgen.physics.model import axes_from_model
from afmgen.run.runtime import simulator  # noqa: F401  (the build cache fixture of conftest)

DT = 1e-8  # s: the largest step of these frames (rk4 is stable up to 3.3e-8 s on nonlinear)
H = 3.35e-10  # m, a monatomic graphite step


@pytest.fixture(scope="module")
def step_sample():
    return build("step", {"size": (6.4e-8, 2.4e-8), "points": (641, 121)})


@pytest.fixture(scope="module")
def gap_step(model, step_sample):
    return scan(model, "nonlinear", step_sample, (6e-8, 2e-8), (64, 2), 200.0, "gap", dt=DT)


def test_flat_uniform_sample_images_flat(model):
    """After settling, a flat uniform sample is flat to far better than 1 pm RMS in both
    modes (z reference), and the z-piezo rests at the equilibrium."""
    flat = build("flat", {"size": (2.4e-8, 2.4e-8), "points": (121, 121)})
    for mode in ("gap", "force"):
        f = scan(model, "nonlinear", flat, (2e-8, 2e-8), (16, 2), 500.0, mode, dt=DT)
        assert f.metrics["rms_height_error"] < 1e-12, mode
        assert np.max(np.abs(f.channels["z_piezo"])) < 1e-12, mode


def test_step_height_in_gap_mode(gap_step):
    m = gap_step.metrics
    assert m["step_height_true"] == pytest.approx(H, rel=1e-12)  # terraces past the tip's reach
    assert m["step_height"] == pytest.approx(H, rel=0.02)
    assert m["step_width_10_90"] == pytest.approx(m["step_width_10_90_true"], rel=0.05)


def test_step_height_in_force_mode(model, step_sample):
    """The force loop is slower than the gap loop (its pole is near 2.4e3 1/s): at 20
    lines/s it settles on both terraces."""
    f = scan(model, "nonlinear", step_sample, (6e-8, 2e-8), (32, 2), 20.0, "force", dt=DT)
    assert f.metrics["step_height"] == pytest.approx(H, rel=0.02)


def test_lattice_period_shows_in_the_fft(model):
    """A 5 nm square lattice over a 40 nm frame: the trace's spectrum peaks at 8 periods
    per frame (the dilation keeps the period: the sphere rests on the maxima)."""
    lat = build("lattice", {"size": (4.4e-8, 2.4e-8), "points": (441, 241), "period": 5e-9, "amplitude": 1e-10})
    f = scan(model, "nonlinear", lat, (4e-8, 2e-8), (64, 2), 200.0, "gap", dt=DT)
    line = f.channels["topography"][0, 0]
    spectrum = np.abs(np.fft.rfft(line - line.mean()))
    assert int(np.argmax(spectrum)) == 8
    assert np.ptp(line) > 1e-12  # a visible corrugation, smaller than the lattice's 100 pm after dilation


def test_material_crosstalk(model):
    """A flat sample whose right half has 1.5 x A_H: in gap mode the image (the surface
    under the tip) shows no boundary, while the z-piezo shows the servo's response to the
    unmodelled force; in force mode the image rises by the change of the local
    equilibrium, z_b(1.5 A_H) - z_b(A_H) = ((1/1.5)^(1/6) - 1) z_b (closed form), within 5 %."""
    dom = build("domains", {"size": (4.4e-8, 2.4e-8), "points": (221, 121), "a_A": 1.5})
    tip = axes_from_model(model.plant)[1]
    dz = (tip.R_H / (30 * 1.5 * tip.A_H)) ** (1 / 6) - (tip.R_H / (30 * tip.A_H)) ** (1 / 6)
    assert dz == pytest.approx(((1 / 1.5) ** (1 / 6) - 1) * tip.z_b, rel=1e-12)
    gap = scan(model, "nonlinear", dom, (4e-8, 2e-8), (32, 2), 200.0, "gap", dt=DT)
    assert abs(gap.metrics["material_crosstalk"]) < 1e-3 * abs(dz)
    assert 0 < abs(gap.metrics["material_crosstalk_z_piezo"]) < 0.5 * abs(dz)
    force = scan(model, "nonlinear", dom, (4e-8, 2e-8), (32, 2), 20.0, "force", dt=DT)
    assert force.metrics["material_crosstalk"] == pytest.approx(dz, rel=0.05)


def test_dilation_of_a_step_is_the_sphere_on_its_edge():
    """Left of a step of height H, within the sphere's reach, the apex stands at
    H + sqrt(R^2 - d^2) - R (the sphere touching the step's corner), and at the lower
    terrace's height beyond the reach sqrt(R^2 - (R - H)^2)."""
    R, dx = 150e-9, 1e-10
    s = build("step", {"size": (4e-8, 1e-9), "points": (401, 11)})
    d = dilate(s.height, s.dx, s.dy, R)
    x = s.x0 + s.dx * np.arange(s.height.shape[1])
    reach = footprint_radius(s.height, R)
    assert reach == pytest.approx(math.sqrt(R**2 - (R - H) ** 2), rel=1e-12)
    near = (x < 0) & (-x < reach - dx)
    want = H + np.sqrt(R**2 - x[near] ** 2) - R
    np.testing.assert_allclose(d[5, near], want, rtol=1e-9, atol=1e-22)
    assert np.all(d[5, x < -reach - dx] == 0) and np.all(d[5, x >= 0] == H)


def test_gwy_and_gsf_read_back_with_orientation(gap_step, tmp_path):
    """The .gwy holds every channel with sizes, units and titles; read back through
    gwyfile its data equal the frame's, row 0 the first line, column 0 its left end (the
    step rises to the right, so the right end of every line is high)."""
    write(gap_step, tmp_path)
    obj = gwyfile.load(str(tmp_path / "scan.gwy"))
    titles = {obj[f"/{n}/data/title"]: n for n in range(len([k for k in obj if k.endswith("/data")]))}
    n = titles["Topography (z reference) (trace)"]
    field = obj[f"/{n}/data"]
    np.testing.assert_array_equal(field.data, gap_step.channels["topography"][0])
    assert (field.xreal, field.yreal, field.xoff, field.yoff) == (6e-8, 2e-8, -3e-8, -1e-8)
    assert field.si_unit_xy.unitstr == "m" and field.si_unit_z.unitstr == "m"
    assert field.data[0, -1] > field.data[0, 0] + 0.9 * H  # orientation: x grows with the column
    assert obj[f"/{n}/meta"]["mode"] == "gap" and obj[f"/{n}/meta"]["afmgen scenario"] == "nonlinear"
    g = read_gsf(tmp_path / "scan_topography_trace.gsf")
    np.testing.assert_array_equal(g["data"], gap_step.channels["topography"][0].astype(np.float32))
    assert (g["xreal"], g["yreal"], g["xy_unit"], g["z_unit"]) == (6e-8, 2e-8, "m", "m")


def test_a_gsf_from_outside_loads_as_a_sample(model, tmp_path):
    """A .gsf written here by hand after the published format (not by afmgen's writer)
    loads as a sample with its size, and its rows in the order of the file."""
    data = np.zeros((3, 4), dtype="<f4")
    data[0, 3] = 1e-10  # first row, last column
    head = b"Gwyddion Simple Field 1.0\nXRes = 4\nYRes = 3\nXReal = 4e-9\nYReal = 3e-9\nXYUnits = m\nZUnits = m\n"
    head += b"\0" * (4 - len(head) % 4)
    path = tmp_path / "outside.gsf"
    path.write_bytes(head + data.tobytes())
    from afmgen.imaging import parse_spec

    s = parse_spec(str(path))
    assert s.height.shape == (3, 4) and s.height[0, 3] == pytest.approx(1e-10, rel=1e-7)
    assert (s.dx, s.dy) == pytest.approx((1e-9, 1e-9)) and s.size == pytest.approx((3e-9, 2e-9))


def test_scan_kernels_match_casadi(model):
    """The generated scan loop's C (through its wrapper) equals CasADi's evaluation of the
    same kernels, at random states and surfaces under the tip."""
    from afmgen.run.build import ensure_built
    from afmgen.run.runtime import _load_wrapper

    rng = np.random.default_rng(3)
    for mode in ("gap", "force"):
        desc = describe(model, "nonlinear", scan=mode)
        sim = _load_wrapper(ensure_built(desc))
        fns = desc.loop.functions
        p = np.array([2e-8, 1e-3, 1e-9, np.inf, np.inf, np.inf, 10.0, 10.0, 10.0, 1e-4])
        for _ in range(20):
            x = np.concatenate([rng.normal(0, 1e-9, 3), rng.normal(0, 1e-3, 3), rng.normal(0, 1e-9, 3),
                                rng.normal(0, 1e-3, 3), rng.normal(0, 1e-10, desc.loop.n_s)])
            s = np.array([rng.normal(0, 2e-10), rng.normal(0, 0.05), rng.normal(0, 0.05), rng.uniform(0.5, 2),
                          rng.uniform(0.5, 2)])
            t = rng.uniform(0, 5e-3)
            want = np.array(fns["rhs"](t, x, p, s)).ravel()
            got = sim.rhs(t, x, p, s)
            np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-12 * np.max(np.abs(want)))


@pytest.mark.parametrize("args, message", [
    (["--sample", "dome"], "sample.kind: must be one of flat, step, lattice, defects, particle, rough, domains, got 'dome'"),
    (["--sample", "step:size=4e-8,points=11"], "--sample: its grid (4e-09 m x 4e-09 m) is coarser than the scan's pixels"),
    (["--sample", "flat:size=1e-8,points=101"], "--size: the frame 2e-08 m x 2e-08 m is outside the sample"),
    (["--sample", "step:wobble=1"], "sample.wobble: unknown key for kind 'step'"),
    (["--sample", "missing.npy"], "--sample: missing.npy: no such file"),
    (["--sample", "flat:size=2.4e-5,points=3001", "--size", "2e-5", "--pixels", "16", "--line-rate", "2e5"],
     "--line-rate: 200000 Hz over 2e-05 m needs at least 126 V on x"),  # (6e6 * 1e-5 + 150 * 8) / 10
])
def test_bad_scans_exit_2_and_write_nothing(tmp_path, capsys, args, message):
    out = tmp_path / "scan"
    defaults = ["--size", "2e-8", "--pixels", "16", "--line-rate", "500"]  # a case's own options come later and win
    code, _, err = run_cli(["scan", "nonlinear", *defaults, *args, "--out", out], capsys)
    assert code == 2 and err.startswith(f"afmgen: {message}") and err.count("\n") == 1, err
    assert not out.exists()


def test_zero_size_is_refused(tmp_path, capsys):
    code, _, err = run_cli(["scan", "nonlinear", "--sample", "flat", "--size", "0", "--pixels", "16", "--line-rate", "500",
                            "--out", tmp_path / "s"], capsys)
    assert code == 2 and "--size: must be X[,Y], finite numbers > 0 in m" in err and not (tmp_path / "s").exists()


def test_npy_needs_its_size(tmp_path):
    np.save(tmp_path / "h.npy", np.zeros((4, 4)))
    from afmgen.imaging import parse_spec

    with pytest.raises(InputError, match="--sample-size: a .npy height map needs its size X,Y in m"):
        parse_spec(str(tmp_path / "h.npy"))
    s = parse_spec(str(tmp_path / "h.npy"), (3e-9, 3e-9))
    assert s.dx == pytest.approx(1e-9) and from_height("h", np.zeros((4, 4)), (3e-9, 3e-9)).size == pytest.approx((3e-9, 3e-9))
