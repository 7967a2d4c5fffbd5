"""A frozen record that is also a read-only mapping of its fields: what the study's results are, and
what their JSON holds."""

from __future__ import annotations

import dataclasses
from collections.abc import Iterator, Mapping
from typing import Any

__all__ = ["MappingRecord"]


class MappingRecord(Mapping):
    """Base of a frozen dataclass whose mapping is its fields in field order, a field that is None left
    out: ``metrics.json`` is written from that mapping (:func:`smcimm.study.metrics.dump_metrics`), so
    the file keeps its keys and their order, and code reads the fields as attributes. Equality is the
    mapping's (a record equals a dict of the same items, e.g. the same record read back from JSON)."""

    __slots__ = ()

    def _keys(self) -> tuple[str, ...]:
        return tuple(f.name for f in dataclasses.fields(self) if getattr(self, f.name) is not None)

    def __getitem__(self, key: str) -> Any:
        if key not in self._keys():
            raise KeyError(key)
        return getattr(self, key)

    def __iter__(self) -> Iterator[str]:
        return iter(self._keys())

    def __len__(self) -> int:
        return len(self._keys())
