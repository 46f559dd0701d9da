"""Stage 7, tools for developers and firmware users: the benchmark behind `make bench`
(``bench``) and the firmware checks behind `make firmware` (``fwcheck``)."""
