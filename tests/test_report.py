"""`afmgen report` on models where some scenarios cannot run: it carries on with the others,
names every scenario it leaves out with its reason (one stderr line each, and in the
report), and its exit code says so (1: written without some; 3: every run faulted)."""

import re

from conftest import ROOT, run_cli

TEXT = (ROOT / "models" / "thesis.toml").read_text()
SOFT = TEXT.replace("k_t_star = 1.0 ", "k_t_star = 0.02 ", 1)  # only pd's loop stays stable
UNSTABLE = ("linear", "nonlinear", "combined-hgo", "cascaded-ehgo")


def test_report_carries_on_without_the_unstable_scenarios(tmp_path, capsys):
    model = tmp_path / "soft.toml"
    model.write_text(SOFT)
    out = tmp_path / "rep"
    code, _, err = run_cli(["report", "--quick", "--model", model, "--out", out], capsys)
    assert code == 1, err
    assert "--force" not in err and "Traceback" not in err
    lines = err.splitlines()
    for sc in UNSTABLE:
        mine = [ln for ln in lines if ln.startswith(f"report: {sc}: refused: ")]
        assert len(mine) == 1, err
        assert re.fullmatch(rf"report: {sc}: refused: the continuous closed loop is unstable \(spectral abscissa "
                            r"[0-9.e+]+ 1/s; its growing mode: [^)]+\); the composite design of \[controller\.\w+\] "
                            r"does not stabilise this plant .*; left out of the report", mine[0]), mine[0]
    assert lines[-1] == (f"afmgen: report: wrote {out / 'report.md'} without 4 of 5 scenarios (linear, nonlinear, "
                         "combined-hgo, cascaded-ehgo: each named above with its reason, and in the report)")
    text = (out / "report.md").read_text()
    table = text.split("## Scenarios left out", 1)[1].split("## Claims checked", 1)[0]
    for sc in UNSTABLE:
        assert re.search(rf"\| {sc} \| the continuous closed loop is unstable \(spectral abscissa", table), table
    assert "| pd |" not in table
    # the stable scenario is reported, the others nowhere else
    assert re.search(r"settling times of e_1 per axis: pd \d+/\d+/\d+ µs \|", text)
    assert "### pd" in text and "### nonlinear" not in text
    assert (out / "figures" / "pd_tip_position.png").is_file()
    assert not (out / "figures" / "linear_tip_position.png").exists()


def test_report_whose_every_run_faults_writes_nothing(tmp_path, capsys):
    """The soft model again, with the tip started 0.2 nm from the sample: pd's run (the only
    stable loop) jumps to contact. No scenario ran: exit 3, the fault named with its scenario,
    nothing written."""
    model = tmp_path / "low.toml"
    model.write_text(SOFT.replace("\nx_t = 3e-9 ", "\nx_t = [3e-9, 3e-9, -1.5e-9] ", 1))
    out = tmp_path / "rep"
    code, _, err = run_cli(["report", "--quick", "--model", model, "--out", out], capsys)
    assert code == 3, err
    lines = err.splitlines()
    assert re.fullmatch(r"report: pd: its raster-reference run failed: simulation: jump-to-contact: .*; left out of "
                        r"the report", [ln for ln in lines if ln.startswith("report: pd:")][0])
    assert re.fullmatch(r"afmgen: low\.toml: report: no scenario ran to its end: linear: the continuous closed loop is "
                        r"unstable .*; pd: its raster-reference run failed: simulation: jump-to-contact: .*", lines[-1])
    assert not out.exists()
