"""Stage 5, running: compile a description's generated C into a shared library cached by
content (``build``), call its C loop and collect SI arrays (``runtime``), and the same
loop in plain numpy as a check and a baseline (``numpy_loop``)."""
