"""Stage 1, the model file: TOML -> validated, frozen, typed :class:`ModelFile`.

``load_model`` reads and validates a file (every key checked for presence, type,
finiteness and range; a violation is an InputError naming the file, key and
constraint), ``parse_model`` the same from text, ``with_changes`` makes a validated
variant (parameter studies). Nothing downstream reads TOML or a raw dict.
"""

from afmgen.modelfile.schema import is_hurwitz, load_model, parse_model, with_changes
from afmgen.modelfile.types import (
    Firmware,
    Initial,
    ModelFile,
    ObserverGains,
    OutputFeedback,
    Plant,
    Raster,
    Scenario,
    Simulation,
    VerifyDomain,
    Weights,
)

__all__ = [
    "Firmware", "Initial", "ModelFile", "ObserverGains", "OutputFeedback", "Plant", "Raster", "Scenario",
    "Simulation", "VerifyDomain", "Weights", "is_hurwitz", "load_model", "parse_model", "with_changes",
]
