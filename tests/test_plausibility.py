"""Plausibility of a model file's values (unit mistakes caught at load) and the output
folders of the writing commands (checked before any work): exit 2, one line, nothing written."""

import os
import sys
from pathlib import Path
from types import SimpleNamespace

import pytest

import afmgen
from afmgen.errors import InputError
from afmgen.paths import DEFAULT_MODEL, GENERATED_DIR
from afmgen.modelfile.schema import load_model, parse_model
from conftest import run_cli

TEXT = DEFAULT_MODEL.read_text()


def _with(old, new):
    assert old in TEXT, old
    return TEXT.replace(old, new, 1)


# (old text, new text, the whole message of parse_model(..., name="bad.toml"))
IMPLAUSIBLE = [
    ("r_t = 150e-9 ", "r_t = 150 ",
     "bad.toml: plant.r_t: 150 m is outside the plausible tip radius in (0, 1e-05] m: given in nm? 150 nm = 1.5e-07 m"),
    ("A_H = 1.865e-19 ", "A_H = 0.1865 ",
     "bad.toml: plant.A_H, plant.R_H: z_b = (R_H / (30 A_H))^(1/6) = 1.7e-12 m is not above "
     "simulation.contact_gap = 2e-10 m: A_H in J (1e-19 scale) and R_H in J m^6 (1e-70 scale)?"),
    ("A_H = 1.865e-19 ", "A_H = 1.865e-15 ",
     "bad.toml: plant.A_H: 1.865e-15 J is outside the plausible Hamaker constant in [1e-21, 1e-17] J: J expected"),
    ("R_H = 1.3596e-70 ", "R_H = 1.3596e-16 ",
     "bad.toml: plant.R_H: 1.3596e-16 J m^6 is outside the plausible repulsive Hamaker constant in [1e-80, 1e-60] "
     "J m^6: given in J nm^6? 1.3596e-16 J nm^6 = 1.3596e-70 J m^6"),
    ("x_t = 3e-9 ", "x_t = 3 ",
     "bad.toml: initial.x_t: |x_t| = 3 m is outside simulation.state_bound = 0.001 m: given in nm? 3 nm = 3e-09 m"),
    ("x_t = 3e-9 ", "x_t = [3e-9, 3e-5, 3e-9] ",
     "bad.toml: initial.x_t[1]: 3e-05 m is outside the plausible |initial tip position| <= 1e-06 m: "
     "given in nm? 3e-05 nm = 3e-14 m"),
    ("x_t = 3e-9 ", "x_t = [3e-9, 3e-9, -1.6e-9] ",
     "bad.toml: initial.x_t[2]: the initial tip-sample gap z_b + x_t,z = 1.02e-10 m is not above "
     "simulation.contact_gap = 2e-10 m: the tip starts in contact (x_t,z is the height above z_b = 1.7e-09 m)"),
    ("z_1 = 1e-8 ", "z_1 = 10 ",
     "bad.toml: initial.z_1: the piezotube's initial position |x_p| = |x_t + z_1/K_t| = 0.1 m "
     "(K_t = k_t_star/epsilon^2 = 100 N/m) is outside simulation.state_bound = 0.001 m: z_1 is a force in N (1e-8 N = 10 nN)?"),
    ("m_t = 2e-12 ", "m_t = 2e-9 ",  # grams
     "bad.toml: plant.m_t: 2e-09 kg is outside the plausible tip mass in [1e-15, 1e-09] kg: given in g? 2e-09 g = 2e-12 kg"),
    ("m_t = 2e-12 ", "m_t = 2 ",  # nanograms
     "bad.toml: plant.m_t: 2 kg is outside the plausible tip mass in [1e-15, 1e-09] kg: given in ng? 2 ng = 2e-12 kg"),
    ("m_p = 3.75e-3 ", "m_p = 3.75 ",  # grams
     "bad.toml: plant.m_p: 3.75 kg is outside the plausible piezotube mass in [1e-06, 1] kg: given in g? 3.75 g = 0.00375 kg"),
    ("k_p = 6e6 ", "k_p = [6e6, 6, 6e6] ",  # N/um
     "bad.toml: plant.k_p[1]: 6 N/m is outside the plausible piezotube stiffness in [100, 1e+10] N/m: "
     "given in N/um? 6 N/um = 6e+06 N/m"),
    ("k_t_star = 1.0 ", "k_t_star = 1e6 ",
     "bad.toml: plant.k_t_star: 1e+06 N/m is outside the plausible scaled cantilever stiffness in [0.0001, 10000] N/m: "
     "given in pN/nm? 1e+06 pN/nm = 1000 N/m"),
    ("T = 10.0 ", "T = 1e6 ",
     "bad.toml: plant.T: 1e+06 N/V is outside the plausible piezotube transformation ratio in [0.0001, 10000] N/V: "
     "given in mN/V? 1e+06 mN/V = 1000 N/V"),
    ("contact_gap = 2e-10 ", "contact_gap = 0.2 ",
     "bad.toml: simulation.contact_gap: 0.2 m is outside the plausible contact gap in [1e-12, 1e-08] m: "
     "given in nm? 0.2 nm = 2e-10 m"),
    ("state_bound = 1e-3 ", "state_bound = 1 ",
     "bad.toml: simulation.state_bound: 1 m is outside the plausible state bound in [1e-08, 0.1] m: "
     "given in mm? 1 mm = 0.001 m"),
]


@pytest.mark.parametrize("old,new,message", IMPLAUSIBLE, ids=[n.split("=")[0].strip() + "=" + n.split("=")[1].strip()
                                                               for _, n, _ in IMPLAUSIBLE])
def test_implausible_values_are_refused_at_load(old, new, message):
    with pytest.raises(InputError) as info:
        parse_model(_with(old, new), name="bad.toml")
    assert str(info.value) == message


@pytest.mark.parametrize("old,new,message", IMPLAUSIBLE[:2] + IMPLAUSIBLE[4:5] + IMPLAUSIBLE[6:7] + IMPLAUSIBLE[8:9],
                         ids=["r_t", "A_H", "x_t", "contact", "m_t"])
def test_implausible_model_exit_2_through_the_cli(old, new, message, tmp_path, capsys, monkeypatch):
    src = tmp_path / "in"
    src.mkdir()
    (src / "bad.toml").write_text(_with(old, new))
    work = tmp_path / "work"
    work.mkdir()
    monkeypatch.chdir(work)
    for args in (["simulate", "nonlinear", "--out", "r.npz"], ["generate"], ["generate", "--out", "gen"]):
        code, _, err = run_cli([*args, "--model", src / "bad.toml"], capsys)
        assert code == 2, err
        assert err == f"afmgen: {message}\n"
        assert "Traceback" not in err
        assert list(work.iterdir()) == []  # nothing written


@pytest.mark.parametrize("changes", [
    {("plant", "r_t"): 150.0},
    {("plant", "A_H"): 0.1865},
    {("initial", "x_t"): (3e-9, 3e-9, -1.6e-9)},
    {("initial", "x_t"): 3.0},
    {("plant", "m_t"): 2e-9},
    {("simulation", "contact_gap"): 2e-9},  # z_b = 1.7 nm is inside it
])
def test_variants_are_checked_too(model, changes):
    with pytest.raises(InputError) as info:
        afmgen.with_changes(model, changes, "study")
    key = ".".join(next(iter(changes)))
    assert key in str(info.value) and "\n" not in str(info.value)


def test_every_shipped_and_test_model_is_plausible():
    for path in [DEFAULT_MODEL, *sorted((Path(__file__).parent / "models").glob("*.toml"))]:
        load_model(path)


# ---- output folders ------------------------------------------------------------------

# command -> (arguments before --out, what --out names: a "file" in the folder or the "folder")
WRITERS = {
    "simulate": (["simulate", "nonlinear"], "r.npz"),
    "plot": (["plot", "run.npz"], "r.png"),
    "generate": (["generate", "pd"], None),
    "verify": (["verify"], None),
    "figures": (["figures"], None),
    "report": (["report", "--quick"], None),
    "bench": (["bench", "--quick"], None),
}


@pytest.fixture
def no_work(monkeypatch):
    """Any computation of a command fails the test: the output check must come first."""
    def boom(*args, **kwargs):
        raise AssertionError("the command computed before checking its output folder")

    import afmgen.modelfile
    import afmgen.tools.bench
    import afmgen.verify.check
    monkeypatch.setattr(afmgen.modelfile, "load_model", boom)
    monkeypatch.setattr(afmgen.verify.check, "verify", boom)
    monkeypatch.setattr(afmgen.tools.bench, "main", boom)


def _read_only(tmp_path):
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o555)
    return ro


def _out(command, folder):
    args, name = WRITERS[command]
    return [*args, "--out", folder / name if name else folder]


def _check_refused(args, capsys, needle):
    code, _, err = run_cli(args, capsys)
    assert code == 2, err
    assert needle in err and err.startswith("afmgen: --out: ")
    assert len(err.strip().splitlines()) == 1 and "Traceback" not in err
    return err


@pytest.mark.parametrize("command", WRITERS)
def test_read_only_output_folder(command, tmp_path, capsys, monkeypatch, no_work):
    monkeypatch.chdir(tmp_path)
    ro = _read_only(tmp_path)
    try:
        _check_refused(_out(command, ro), capsys, "is not writable")
        if WRITERS[command][1] is None:  # a folder that would be created in the read-only one
            _check_refused(_out(command, ro / "new"), capsys, "is not writable")
        assert list(ro.iterdir()) == []
    finally:
        ro.chmod(0o755)
    assert [p.name for p in tmp_path.iterdir()] == ["ro"]  # nothing written


@pytest.mark.skipif(not sys.platform.startswith("linux") or not Path("/proc/self").is_dir(), reason="needs /proc")
@pytest.mark.parametrize("command", WRITERS)
def test_output_under_proc(command, tmp_path, capsys, monkeypatch, no_work):
    monkeypatch.chdir(tmp_path)
    name = WRITERS[command][1]
    target = Path("/proc") / (f"afmgen-x{Path(name).suffix}" if name else "afmgen-x")
    args = [*WRITERS[command][0], "--out", target]
    _check_refused(args, capsys, "'/proc'")
    assert not target.exists() and list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("command", WRITERS)
def test_output_folder_inside_a_file(command, tmp_path, capsys, monkeypatch, no_work):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "plain").write_text("x")
    _check_refused(_out(command, tmp_path / "plain"), capsys, "is a file")
    if WRITERS[command][1] is None:
        _check_refused(_out(command, tmp_path / "plain" / "sub"), capsys, "is a file, not a folder")
    assert [p.name for p in tmp_path.iterdir()] == ["plain"] and (tmp_path / "plain").read_text() == "x"


@pytest.mark.parametrize("command", ["generate", "verify", "figures", "report"])
def test_default_output_folder_in_an_unwritable_current_folder(command, tmp_path, capsys, monkeypatch, no_work):
    ro = _read_only(tmp_path)
    monkeypatch.chdir(ro)
    try:
        err = _check_refused(WRITERS[command][0], capsys, "is not writable")
        assert "'.'" in err
        assert list(ro.iterdir()) == []
    finally:
        ro.chmod(0o755)


def test_default_verify_folder_when_out_is_a_file(tmp_path, capsys, monkeypatch, no_work):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "out").write_text("x")
    err = _check_refused(["verify"], capsys, "'out' is a file, not a folder")
    assert "the default folder 'out/verify'" in err


def _snapshot(folder):
    return {p: p.stat().st_mtime_ns for p in sorted(folder.rglob("*"))}


def test_generate_writes_generated_in_the_current_folder(tmp_path, capsys, monkeypatch):
    before = _snapshot(GENERATED_DIR / "pd")
    monkeypatch.chdir(tmp_path)
    code, out, err = run_cli(["generate", "pd"], capsys)
    assert code == 0, err
    assert out == f"generated generated/pd/ ({len(list((tmp_path / 'generated' / 'pd').iterdir()))} files)\n"
    assert [p.name for p in tmp_path.iterdir()] == ["generated"]
    assert [p.name for p in (tmp_path / "generated").iterdir()] == ["pd"]
    for name in os.listdir(tmp_path / "generated" / "pd"):  # the committed tree, byte for byte
        assert (tmp_path / "generated" / "pd" / name).read_bytes() == (GENERATED_DIR / "pd" / name).read_bytes()
    assert _snapshot(GENERATED_DIR / "pd") == before  # the repository's tree is untouched


def test_default_verify_and_report_folders_are_in_the_current_folder(tmp_path, capsys, monkeypatch, model):
    import afmgen.report.document
    import afmgen.modelfile
    import afmgen.verify.check

    seen = {}
    monkeypatch.setattr(afmgen.modelfile, "load_model", lambda path=None: model)
    monkeypatch.setattr(afmgen.verify.check, "verify", lambda *a, **k: SimpleNamespace(passed=True, failing=lambda kind=None: [], ids=lambda: []))
    monkeypatch.setattr(afmgen.verify.check, "table", lambda result: "")
    monkeypatch.setattr(afmgen.verify.check, "write", lambda result, out: seen.setdefault("verify", out) / "report.md")
    monkeypatch.setattr(afmgen.report.document, "build", lambda m, out, quick=False: seen.setdefault("report", out))
    monkeypatch.chdir(tmp_path)
    assert run_cli(["verify", "--quiet"], capsys)[0] == 0
    assert run_cli(["report"], capsys)[0] == 0
    assert seen == {"verify": Path("out") / "verify", "report": Path("out")}
    assert list(tmp_path.iterdir()) == []  # the stand-ins wrote nothing, and the check made nothing
