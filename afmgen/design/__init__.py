"""Stage 3, the design: the continuous laws of chapters 3-4 and the PD baseline
(``laws``), the closed loop assembled with its linear forms (``loop``), the sampled-data
design of the firmware controller (``sampled``), step-size stability (``stability``),
and the one description of a scenario that every later stage reads (``describe``)."""

# name -> module that defines it, imported on first use: a run from the caches reads
# afmgen.design.safety without the design's CasADi, scipy and mpmath.
_API = {"Description": "afmgen.design.description", "describe": "afmgen.design.description",
        "Design": "afmgen.design.laws", "design": "afmgen.design.laws"}

__all__ = [*_API]


def __getattr__(name: str):
    if name in _API:
        import importlib  # noqa: PLC0415

        return getattr(importlib.import_module(_API[name]), name)
    raise AttributeError(f"module 'afmgen.design' has no attribute {name!r}")
