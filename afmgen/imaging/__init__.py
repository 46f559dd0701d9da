"""Imaging stage: samples, the tip-dilated surface, raster frames of a scenario's loop
over a sample, image metrics and Gwyddion export (docs/imaging.md). It comes after the
run stage (it calls afmgen.run.runtime.simulate with the imaging loop)."""

from afmgen.imaging.samples import KINDS, Sample, build, parse_spec
from afmgen.imaging.scan import Frame, scan

__all__ = ["KINDS", "Frame", "Sample", "build", "parse_spec", "scan"]
