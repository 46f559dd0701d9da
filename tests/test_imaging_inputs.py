"""Imaging inputs a new user gives: tall samples (the tip dilation's exactness, memory and
time), damaged Gwyddion files, sample sizes as X,Y on the command line, frames larger
than their sample, and the .gwy read back through AFMReader as TopoStats users read it."""

import math
import re
import time
import tracemalloc

import gwyfile
import numpy as np
import pytest
from conftest import run_cli
from scipy import ndimage

from afmgen.imaging import build, parse_spec, scan
from afmgen.imaging.dilation import dilate, footprint_radius
from afmgen.imaging.export import write
from afmgen.imaging.samples import Sample

R = 150e-9  # m, the thesis' tip radius
DT = 1e-8  # s


def _grey_dilation(height, dx, dy, r_t):
    """The dilation as scipy computes it over the whole footprint rectangle: the reference
    the blockwise method must equal bit for bit."""
    reach = footprint_radius(height, r_t)
    ri, rj = int(math.floor(reach / dx)), int(math.floor(reach / dy))
    if ri == 0 and rj == 0:
        return np.array(height, dtype=float)
    di, dj = np.arange(-ri, ri + 1) * dx, np.arange(-rj, rj + 1) * dy
    D2 = dj[:, None] ** 2 + di[None, :] ** 2
    inside = D2 <= r_t**2
    cap = np.sqrt(np.maximum(r_t**2 - D2, 0.0)) - r_t
    return ndimage.grey_dilation(height, footprint=inside, structure=np.where(inside, cap, 0.0), mode="nearest")


def _surfaces():
    yield build("step", {"size": (1e-8, 1e-9), "points": (101, 11)})
    yield build("lattice", {"size": (1.2e-8, 8e-9), "points": (61, 41), "period": 5e-9, "amplitude": 1e-10})
    yield build("defects", {"size": (1.2e-8, 1e-8), "points": (61, 51)})
    yield build("rough", {"size": (8e-9, 1.4e-8), "points": (41, 71), "rms": 5e-11})
    yield build("particle", {"size": (8e-9, 8e-9), "points": (33, 33), "radius": 1e-9})
    rng = np.random.default_rng(7)
    for _ in range(4):  # odd shapes, unequal spacings, a reach beyond the grid on one axis
        ny, nx = (int(v) for v in rng.integers(2, 30, 2))
        dx, dy = (float(v) for v in rng.uniform(1e-10, 6e-10, 2))
        h = rng.normal(0.0, 10 ** rng.uniform(-11, -9.5), (ny, nx))
        yield Sample("random", h, np.ones_like(h), np.ones_like(h), 0.0, 0.0, dx, dy)


@pytest.mark.parametrize("sample", list(_surfaces()), ids=lambda s: f"{s.name}-{s.height.shape[0]}x{s.height.shape[1]}")
def test_dilation_equals_scipy_bit_for_bit(sample):
    got = dilate(sample.height, sample.dx, sample.dy, R)
    want = _grey_dilation(sample.height, sample.dx, sample.dy, R)
    assert got.shape == want.shape and np.array_equal(got, want)


@pytest.mark.parametrize("radius", [5e-9, 2e-9])
def test_tall_particle_dilates_exactly_in_bounded_memory(radius, fresh_memos):
    """The built-in particle (10 nm tall, and its default radius 2 nm) on the default 201 x 201 grid,
    a reach of 170-270 grid points, which took scipy beyond any memory. Against the closed
    form, the sphere of radius r_t + r about the particle's centre (r above the plane)
    lowered by r_t, h_dil = r + sqrt((r_t + r)^2 - rho^2) - r_t (or the plane, 0), which
    the sampled particle approaches from below (here within 10 pm); time and memory with
    generous margins (about a second and 50 MB measured)."""
    s = build("particle", {"radius": radius})
    fresh_memos()  # dilated here, not taken from this process' memo
    tracemalloc.start()
    t0 = time.perf_counter()
    try:
        got = dilate(s.height, s.dx, s.dy, R)
        wall = time.perf_counter() - t0
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    ny, nx = s.height.shape
    X, Y = np.meshgrid(s.x0 + s.dx * np.arange(nx), s.y0 + s.dy * np.arange(ny))
    closed = np.maximum(radius + np.sqrt(np.maximum((R + radius) ** 2 - X**2 - Y**2, 0.0)) - R, 0.0)
    assert np.max(got - closed) < 1e-20 and np.min(got - closed) > -1e-11
    assert got.max() == pytest.approx(2 * radius, rel=1e-12)
    assert wall < 60 and peak < 1e9, (wall, peak)


def test_tall_particle_scans_and_the_summary_says_where_the_time_went(tmp_path, capsys):
    out = tmp_path / "scan"
    code, stdout, err = run_cli(["scan", "nonlinear", "--sample", "particle", "--size", "4e-8", "--pixels", "16,4",
                                 "--line-rate", "200", "--dt", "1e-8", "--out", out], capsys)
    assert code == 0, err
    m = re.search(r"wall (\S+) s for the frame \(loop (\S+) s, tip dilation (\S+) s, the rest building or loading "
                  r"the loop and the metrics; files not included\)", stdout)
    assert m, stdout
    frame, loop, dilation = (float(v) for v in m.groups())
    assert loop > 0 and dilation >= 0 and frame >= loop + dilation - 0.02  # two-decimal rounding of each
    assert (out / "scan.gwy").is_file()


# --- Gwyddion files -----------------------------------------------------------------------

@pytest.fixture(scope="module")
def square_frame(model):
    """A square frame (16 x 16 px over 20 nm) across a step: the kind AFMReader reads right."""
    s = build("step", {"size": (2.4e-8, 2.4e-8), "points": (121, 121)})
    return scan(model, "nonlinear", s, (2e-8, 2e-8), (16, 16), 500.0, "gap", dt=DT)


@pytest.fixture(scope="module")
def scan_gwy(square_frame, tmp_path_factory):
    folder = tmp_path_factory.mktemp("square")
    write(square_frame, folder)
    return folder / "scan.gwy"


def test_height_channel_reads_back_through_afmreader(square_frame, scan_gwy):
    """AFMReader (TopoStats' loader) finds the channel titled Height and reads the
    topography trace in nm with the right shape, pixel size and orientation."""
    from AFMReader.gwy import load_gwy
    from loguru import logger

    logger.disable("AFMReader")
    image, px_to_nm = load_gwy(scan_gwy, channel="Height")
    trace = square_frame.channels["topography"][0]
    assert image.shape == (16, 16)
    assert px_to_nm == pytest.approx(2e-8 / 16 * 1e9, rel=1e-12)
    np.testing.assert_array_equal(image, trace * 1e9)
    # orientation: the 0.335 nm step rises to the right (the left end, 10 nm from it, still on the tip's rounding)
    assert np.all(image[:, -1] == pytest.approx(0.335, rel=1e-3)) and np.all(image[:, 0] < 0.1)
    obj = gwyfile.load(str(scan_gwy))
    n = [k.split("/")[1] for k in obj if k.endswith("/data/title") and obj[k] == "Height"]
    assert len(n) == 1 and obj[f"/{n[0]}/data"].si_unit_z.unitstr == "m"


def _scan_with(sample, tmp_path, capsys):
    out = tmp_path / "out"
    code, _, err = run_cli(["scan", "nonlinear", "--sample", sample, "--size", "2e-8", "--pixels", "16", "--line-rate", "500",
                            "--dt", "1e-8", "--out", out], capsys)
    assert not out.exists() and "Traceback" not in err and err.count("\n") == 1, err
    return code, err


def test_truncated_gwy_says_it_is_cut_short(scan_gwy, tmp_path, capsys):
    raw = scan_gwy.read_bytes()
    trunc = tmp_path / "trunc.gwy"
    trunc.write_bytes(raw[:5000])  # head -c 5000 scan.gwy > trunc.gwy
    code, err = _scan_with(trunc, tmp_path, capsys)
    assert code == 2
    assert err == f"afmgen: --sample: trunc.gwy: the file is cut short: 5000 bytes of the {len(raw)} its header announces (an incomplete copy?)\n"


def test_random_bytes_are_not_a_gwy_file(tmp_path, capsys):
    path = tmp_path / "noise.gwy"
    path.write_bytes(np.random.default_rng(1).integers(0, 256, 3000, dtype=np.uint8).tobytes())
    code, err = _scan_with(path, tmp_path, capsys)
    assert code == 2 and err == "afmgen: --sample: noise.gwy: not a Gwyddion .gwy file: it does not begin with the GWYP signature\n"


def test_a_field_with_too_few_values_is_named(scan_gwy, tmp_path, capsys):
    """A complete file whose first field's xres no longer matches its data (17 x 16 for 256 values)."""
    raw = bytearray(scan_gwy.read_bytes())
    at = raw.find(b"xres\0i") + 6
    assert int.from_bytes(raw[at : at + 4], "little") == 16
    raw[at : at + 4] = (17).to_bytes(4, "little")
    path = tmp_path / "damaged.gwy"
    path.write_bytes(bytes(raw))
    code, err = _scan_with(path, tmp_path, capsys)
    assert code == 2
    assert err == ("afmgen: --sample: damaged.gwy: the data field /0/data holds 256 values for xres x yres = 17 x 16 "
                   "(a damaged or incomplete file)\n")


def test_our_own_gwy_still_loads_as_a_sample(scan_gwy, square_frame):
    s = parse_spec(str(scan_gwy))
    np.testing.assert_array_equal(s.height, square_frame.channels["topography"][0])
    assert (s.dx, s.dy) == pytest.approx((2e-8 / 16, 2e-8 / 16), rel=1e-12)


# --- sample sizes and frames ----------------------------------------------------------------

def test_sample_sizes_as_pairs_on_the_command_line():
    plain = parse_spec("step:size=2e-7,1e-7,points=101,51,height=6.7e-10")
    bracket = parse_spec("step:height=6.7e-10,size=[2e-7,1e-7],points=[101,51]")
    for s in (plain, bracket):
        assert s.height.shape == (51, 101) and s.size == pytest.approx((2e-7, 1e-7), rel=1e-12)
        assert (s.dx, s.dy) == pytest.approx((2e-9, 2e-9), rel=1e-12) and s.height.max() == 6.7e-10
    np.testing.assert_array_equal(plain.height, bracket.height)
    assert parse_spec("step:size=3e-8").size == pytest.approx((3e-8, 3e-8), rel=1e-12)


def test_the_enlarged_sample_the_message_gives_runs(tmp_path, capsys):
    """A frame larger than the default sample: the message's --sample spec, used as given,
    covers the frame on the same grid and the scan runs."""
    args = ["scan", "nonlinear", "--size", "6e-8,2e-8", "--pixels", "8,2", "--line-rate", "500", "--dt", "1e-8"]
    code, _, err = run_cli([*args, "--sample", "step", "--out", tmp_path / "a"], capsys)
    assert code == 2 and err.count("\n") == 1, err
    m = re.search(r"enlarge the sample: --sample (\S+) \(the same 2e-10 m grid\)$", err.strip())
    assert m and m.group(1) == "step:size=6e-08,4e-08,points=301,201", err
    code, _, err = run_cli([*args, "--sample", m.group(1), "--out", tmp_path / "b"], capsys)
    assert code == 0, err
