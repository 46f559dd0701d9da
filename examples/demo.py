"""`make demo`: run every scenario of the thesis model on both references, write results.

Writes out/<scenario>_<reference>.npz and out/summary.md, prints the summary, then
writes the figures and out/report.md (afmgen.report.document), and runs `afmgen verify` into
out/verify/ (its table goes into the summary too).
"""

from __future__ import annotations

import sys
from pathlib import Path

from afmgen import AfmgenError, load_model, simulate, summary, verify, write_npz
from afmgen.report.document import build
from afmgen.run.runtime import REFERENCES
from afmgen.verify import table, write

OUT = Path(__file__).resolve().parent.parent / "out"


def main() -> int:
    model = load_model()
    OUT.mkdir(exist_ok=True)
    blocks = []
    for scenario in model.scenarios:
        for reference in REFERENCES:
            try:
                res = simulate(model, scenario, reference=reference, progress=sys.stderr.isatty())
            except AfmgenError as exc:
                blocks.append(f"## {scenario}, {reference}\n\nFAILED: {exc}\n")
                continue
            name = f"{scenario}_{reference}.npz"
            write_npz(res, OUT / name)
            blocks.append(f"## {scenario}, {reference} -> out/{name}\n\n```\n{summary(res)}\n```\n")
    checked = verify(model, progress=sys.stderr.isatty())
    write(checked, OUT / "verify")
    blocks.append(f"## afmgen verify -> out/verify/report.md\n\n```\n{table(checked)}\n```\n")
    text = f"# afmgen demo: model {model.name} (sha256 {model.sha256[:12]})\n\n" + "\n".join(blocks)
    (OUT / "summary.md").write_text(text)
    print(text)
    report = build(model, OUT)  # figures, sweeps, claims: out/report.md
    print(f"report: {report.relative_to(OUT.parent)}")
    return 1 if "FAILED" in text else 0


if __name__ == "__main__":
    sys.exit(main())
