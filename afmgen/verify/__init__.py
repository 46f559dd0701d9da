"""Stage 6a, verification: the conditions of Assumption 2.3.1 and Appendices A/B over a
domain (``conditions``, with interval proofs in ``certify``), the closed-loop spectra by
two methods (``spectrum``), and the report of both (``check``).

``afmgen.verify`` is both this package and the API function ``afmgen.verify(model, ...)``
(docs/api.md): once the package is imported, ``afmgen.verify`` names the package, so the
package itself is made callable and calls :func:`afmgen.verify.check.verify`.
"""

import sys
import types

from afmgen.verify.check import Verification, exit_code, read_expect, table, verify, write

__all__ = ["Verification", "exit_code", "read_expect", "table", "verify", "write"]


class _CallablePackage(types.ModuleType):
    def __call__(self, *args, **kwargs) -> Verification:
        return verify(*args, **kwargs)


sys.modules[__name__].__class__ = _CallablePackage
