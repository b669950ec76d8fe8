"""MkDocs hooks for the API site (mkdocs.yml ``hooks``).

The docstrings write units and shapes in square brackets (``distance [m]``,
``index [N + 1, K, V]``, ``KP[10] [N·m/rad]``). Python-Markdown reads two bracket groups in
a row as a reference-style link, and mkdocs-autorefs then reports an unresolved
cross-reference for the unit or shape, which ``mkdocs build --strict`` turns into a failure.
This hook drops exactly those reports: a target that is not a dotted Python path (no ``.``,
or containing a space, comma or ``·``). Unresolved references to real objects
(``compassgait.mdp.grid.Grid``) still warn and still fail the strict build.
"""

from __future__ import annotations

import logging
import re

__all__ = ["on_config"]

_TARGET = re.compile(r"Could not find cross-reference target '([^']*)'")


def _is_unit_or_shape(target: str) -> bool:
    return "." not in target or any(c in target for c in " ,·")


class _UnitRefFilter(logging.Filter):
    def filter(self, record: logging.LogRecord) -> bool:
        m = _TARGET.search(record.getMessage())
        return not (m and _is_unit_or_shape(m.group(1)))


def on_config(config, **kwargs):
    logging.getLogger("mkdocs.plugins.mkdocs_autorefs._internal.plugin").addFilter(
        _UnitRefFilter())
    return config
