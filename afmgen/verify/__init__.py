"""Stage 6a, verification: the conditions of Assumption 2.3.1 and Appendices A/B over a
domain (``conditions``, with interval proofs in ``certify``), the closed-loop spectra by
two methods (``spectrum``), and the report of both (``check``)."""

from afmgen.verify.check import Verification, table, verify, write

__all__ = ["Verification", "table", "verify", "write"]
