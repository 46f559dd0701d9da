"""afmgen: symbolic AFM model and near-optimal controllers turned into verified, embeddable C.

The public Python API (documented in docs/api.md)::

    import afmgen
    model = afmgen.load_model()                                  # models/thesis.toml
    soft = afmgen.with_changes(model, {("plant", "epsilon"): 0.05}, "eps 0.05")
    desc = afmgen.describe(model, "nonlinear")                   # design solved once
    res = afmgen.simulate(model, "nonlinear", reference="raster", t_end=1e-3)
    res.t, res.x_t, res.x_ref, res.e_1, res.u                    # SI arrays
    ens = afmgen.simulate_many(model, "nonlinear", params="raster", n=256, t_end=2e-5)  # 256 trajectories, one call
    fw = afmgen.simulate_sampled(model, "nonlinear", float32=True)  # the firmware in the loop
    afmgen.write_npz(res, "run.npz")
    files = afmgen.generate(model, "nonlinear")                  # {file name: text}
    checked = afmgen.verify(model)

The stages, one subpackage each, in the direction data flows: ``modelfile`` (model file ->
typed model), ``physics`` (model and observer equations), ``design`` (laws, loop,
sampled-data design, the scenario description), ``codegen`` (description -> C and
Python files), ``run`` (build, C loop, numpy loop), ``verify`` and ``report``
(analysis of designs and runs), ``tools`` (benchmark, firmware checks).
"""

__version__ = "0.1.0"

# name -> module that defines it; imported on first use, so that `import afmgen` (and
# the command line) stays fast and the stages import each other in one direction only.
_API = {
    "load_model": "afmgen.modelfile",
    "parse_model": "afmgen.modelfile",
    "with_changes": "afmgen.modelfile",
    "ModelFile": "afmgen.modelfile",
    "describe": "afmgen.design",
    "Description": "afmgen.design",
    "simulate": "afmgen.run.runtime",
    "Result": "afmgen.run.runtime",
    "write_npz": "afmgen.run.runtime",
    "summary": "afmgen.report.summary",
    "simulate_many": "afmgen.run.ensemble",
    "Ensemble": "afmgen.run.ensemble",
    "simulate_sampled": "afmgen.run.firmware_loop",
    "scan": "afmgen.imaging",
    "Adc": "afmgen.run.firmware_loop",
    "generate": "afmgen.codegen",
    "write_tree": "afmgen.codegen",
    "verify": "afmgen.verify",
    "AfmgenError": "afmgen.errors",
    "InputError": "afmgen.errors",
    "BuildError": "afmgen.errors",
    "SimulationFault": "afmgen.errors",
}

__all__ = ["__version__", *_API]


def __dir__() -> list[str]:
    """The public API (``__all__``): the lazy names are no module attributes until used,
    so ``dir(afmgen)`` (and completion in a shell) would not show them otherwise."""
    return sorted(__all__)


def __getattr__(name: str):
    if name in _API:
        import importlib  # noqa: PLC0415

        return getattr(importlib.import_module(_API[name]), name)
    raise AttributeError(f"module 'afmgen' has no attribute {name!r}")
