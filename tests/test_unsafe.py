"""A design whose sampled (firmware) loop is unstable is refused by `afmgen generate` and
`afmgen.codegen.generate`, one whose continuous loop is unstable also by the simulation
build, unless forced; forced, every banner says so.

The case: the thesis' law at [firmware] Ts = 1 us (the cascade keeps its own Ts)."""

import re

import pytest
from conftest import ROOT, SCENARIOS, run_cli

from afmgen.codegen import generate
from afmgen.design import safety
from afmgen.design.description import describe
from afmgen.design.firmware import largest_stable_Ts, spectral_radius
from afmgen.errors import InputError
from afmgen.run.build import checked, ensure_built
from afmgen.modelfile import load_model, with_changes

TS = 1e-6
MESSAGE = re.compile(r"(?:(?<![\w-])(?P<scenario>[a-z][\w-]*): )?the sampled loop at Ts = (?P<Ts>\S+) s is unstable "
                     r"\(spectral radius (?P<radius>[^;]+); its growing mode: [^;]+\); the continuous law sampled at Ts: "
                     r"the largest stable Ts is (?P<bound>\S+) s")


@pytest.fixture(scope="module")
def one_us_file(tmp_path_factory):
    text = (ROOT / "models" / "thesis.toml").read_text()
    changed, n = re.subn(r"(?m)^Ts = 1e-9 ", f"Ts = {TS:g} ", text)
    assert n == 1
    path = tmp_path_factory.mktemp("model") / "one_us.toml"
    path.write_text(changed)
    return path


@pytest.fixture(scope="module")
def one_us(model):
    return with_changes(model, {("firmware", "Ts"): TS}, "1 us")


def _numbers(text, model, scenario, named=True):
    """The scenario (if the text names it: not in a banner, which names it already), radius
    and bound of an unsafe message, checked against a second computation of each (to the
    printed digits)."""
    m = MESSAGE.search(text)
    assert m, text
    assert m["scenario"] == (scenario if named else None) and float(m["Ts"]) == TS
    desc = describe(model, scenario)
    radius = spectral_radius(desc, TS)
    bound = largest_stable_Ts(desc, Ts_min=1e-14)
    assert radius > 1 and float(m["radius"]) == pytest.approx(radius, rel=1e-3)
    assert float(m["bound"]) == pytest.approx(bound, rel=5e-3)
    assert spectral_radius(desc, 0.97 * bound) < 1 < spectral_radius(desc, 1.05 * bound)
    return m


def test_generate_command_names_every_unsafe_scenario_and_writes_the_safe_ones(one_us_file, tmp_path, capsys):
    """At [firmware] Ts = 1 us the thesis laws' sampled loops are unstable; the cascade
    keeps its own Ts and is safe: each refused scenario gets its line with its numbers,
    the safe one is written, exit 2."""
    out = tmp_path / "D"
    code, stdout, err = run_cli(["generate", "--model", one_us_file, "--out", out], capsys)
    model = load_model(one_us_file)
    safe = [n for n in SCENARIOS if spectral_radius(describe(model, n), model.scenario(n).Ts) < 1]
    assert safe == ["cascaded-ehgo"]
    assert code == 2
    assert stdout.splitlines() == [f"generated D/{n}/ (15 files)" for n in safe]
    lines = err.strip().splitlines()
    assert len(lines) == len(SCENARIOS) - len(safe), err
    for line, n in zip(lines, [n for n in SCENARIOS if n not in safe]):
        assert line.startswith(f"afmgen: generate: {n}: ") and line.endswith("use --force to generate it anyway")
        _numbers(line, model, n)
    assert sorted(p.name for p in out.iterdir()) == safe


def test_generate_command_refuses_one_scenario_and_writes_nothing(one_us_file, tmp_path, capsys):
    out = tmp_path / "D"
    code, stdout, err = run_cli(["generate", "--model", one_us_file, "--out", out, "pd"], capsys)
    assert code == 2 and stdout == "" and len(err.strip().splitlines()) == 1, err
    _numbers(err, load_model(one_us_file), "pd")
    assert not out.exists()


def test_generate_command_force_writes_with_warning(one_us_file, tmp_path, capsys):
    out = tmp_path / "D"
    code, stdout, err = run_cli(["generate", "--model", one_us_file, "--out", out, "--force", "pd"], capsys)
    assert code == 0, err
    assert "generated D/pd/" in stdout and "WARNING" in err
    headers = sorted((out / "pd").glob("*.h"))
    assert headers
    for h in headers:
        banner = h.read_text().split("*/", 1)[0]
        assert "WARNING: generated with --force: " in banner, h.name
        _numbers(banner, load_model(one_us_file), "pd", named=False)
        assert "for scenario 'pd'" in banner
    assert "WARNING: generated with --force" in (out / "pd" / "Makefile").read_text().splitlines()[1]


def test_api_generate_refuses_unless_forced(one_us):
    with pytest.raises(InputError) as exc:
        generate(one_us, "pd")
    assert len(str(exc.value).splitlines()) == 1
    _numbers(str(exc.value), one_us, "pd")
    files = generate(one_us, "pd", force=True)
    assert all("WARNING: generated with --force" in files[n] for n in files if n.endswith((".h", ".c")))
    assert "WARNING" not in files["design.json"]


def test_build_refuses_an_unstable_loop_unless_forced(one_us, model):
    """The simulation library holds the loop, not the firmware library: the 1 us firmware
    does not stop a simulation build, an unstable continuous loop does (the combined
    observer as printed, (5.9)/(5.10) literal, has an unstable linearisation)."""
    built = ensure_built(describe(one_us, "pd"))
    assert "WARNING" not in (built.path / "pd_sim.h").read_text()
    literal = with_changes(model, {("observer", "combined", "literal"): True}, "literal")
    desc = describe(literal, "combined-hgo")
    a = safety.abscissa(desc)
    assert a > 0
    with pytest.raises(InputError) as exc:
        ensure_built(desc)
    assert str(exc.value).startswith(f"build: combined-hgo: the continuous closed loop is unstable (spectral abscissa "
                                     f"{a:.4g} 1/s; its growing mode: ")
    assert str(exc.value).endswith("; the observer is the cause: the state-feedback loop of the same law (nonlinear) is "
                                   "stable; see [observer.combined] (eps_h, literal); use --force to build it anyway")
    built = ensure_built(desc, force=True)
    assert "WARNING: generated with --force: the continuous closed loop is unstable" in \
        (built.path / "combined_hgo_sim.h").read_text()


def test_thesis_model_is_safe(model):
    """Every scenario of the thesis model: continuous loop and firmware sampled loop stable,
    cached (derived cache) and uncached checks agree."""
    for sc in SCENARIOS:
        desc = describe(model, sc)
        v = checked(desc)
        assert v.safe, v.message
        assert v.abscissa < 0 and v.radius < 1 and v.largest_stable_Ts is None
        assert v.radius == pytest.approx(spectral_radius(desc, desc.scenario.Ts), rel=1e-12)
    assert not safety.check(describe(model, "pd")).warning


def test_generate_of_thesis_model_has_no_warning(model, tmp_path, capsys):
    code, _, err = run_cli(["generate", "--out", tmp_path / "g", "linear"], capsys)
    assert code == 0 and err == "", err
    assert "WARNING" not in (tmp_path / "g" / "linear" / "linear_ctrl.h").read_text()
