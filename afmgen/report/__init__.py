"""Stage 6b, reporting: the thesis' figures per scenario (``figures``), sweeps and
derived numbers (``analysis``), and ``out/report.md`` with the claims checked
(``document``)."""
