"""An import-linter contract type for layer-1 modules that have not landed yet.

import-linter's own ``forbidden`` contract stops with "Module ... does not exist" when a
source module is absent, and only ``layers`` contracts know optional modules. The wire
protocol (``global_server.protocol``) belongs to layer 1 before its file exists, so that
the day it lands it is already inside the rule: this contract is a ``forbidden`` contract
whose absent source modules are reported and skipped, and checked as soon as they exist.
"""

from __future__ import annotations

from grimp import ImportGraph
from importlinter.contracts.forbidden import ForbiddenContract
from importlinter.domain.contract import ContractCheck


class ForbiddenWhenPresentContract(ForbiddenContract):
    """``forbidden``, but a source module that does not exist (yet) is skipped with a warning."""

    type_name = "forbidden_when_present"

    def check(self, graph: ImportGraph, verbose: bool) -> ContractCheck:
        sources = set(self.source_modules)  # type: ignore[arg-type]
        absent = sorted(e.expression for e in sources if "*" not in e.expression and e.expression not in graph.modules)
        present = {e for e in sources if e.expression not in absent}
        warnings = [f"{name} does not exist yet: checked once it does" for name in absent]
        if not present:
            return ContractCheck(kept=True, warnings=warnings)
        self.source_modules = present  # type: ignore[assignment]
        result = super().check(graph, verbose)
        result.warnings = [*(result.warnings or []), *warnings]
        return result
