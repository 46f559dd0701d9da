"""Stage 3, the design: the continuous laws of chapters 3-4 and the PD baseline
(``laws``), the closed loop assembled with its linear forms (``loop``), the sampled-data
design of the firmware controller (``sampled``), step-size stability (``stability``),
and the one description of a scenario that every later stage reads (``describe``)."""

from afmgen.design.description import Description, describe
from afmgen.design.laws import Design, design

__all__ = ["Description", "Design", "describe", "design"]
