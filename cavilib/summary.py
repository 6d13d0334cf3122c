"""Typed stage summaries: dataclasses that write themselves as the JSON a notebook reads.

A stage builds its summary as a dataclass (fields with units in their names, e.g. ``area_mm2``),
its facts read those fields, and ``to_dict()`` gives the nested dict written to
``summary.json``, so the file format stays the data contract (docs/design.md) while the code
gets names a type checker and a reader can follow.
"""
from __future__ import annotations

import dataclasses
from typing import Any

__all__ = ["Summary", "to_dict", "quartiles", "median_or_none"]


def to_dict(obj: Any) -> Any:
    """Turn a (nested) summary into plain dicts and lists.

    Parameters
    ----------
    obj : dataclass, dict, list, tuple or scalar
        A summary or any value inside one. Dataclass fields become keys in field order;
        fields whose value is ``None`` and whose metadata says ``omit_none`` are left out.

    Returns
    -------
    dict, list or scalar
        Plain Python containers (numpy scalars and arrays are left for ``io.write_json``).

    Examples
    --------
    >>> from dataclasses import dataclass
    >>> @dataclass
    ... class Fit(Summary):
    ...     ratio_mm2_px: float
    >>> Fit(0.25).to_dict()
    {'ratio_mm2_px': 0.25}
    """
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        out = {}
        for f in dataclasses.fields(obj):
            value = getattr(obj, f.name)
            if value is None and f.metadata.get("omit_none"):
                continue
            out[f.metadata.get("key", f.name)] = to_dict(value)
        return out
    if isinstance(obj, dict):
        return {k: to_dict(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [to_dict(v) for v in obj]
    return obj


class Summary:
    """Mixin for summary dataclasses: ``to_dict()`` and dict-style reading.

    ``summary["key"]``, ``get``, ``in``, iteration, ``keys()`` and ``items()`` keep working for
    callers (and notebooks) that read a summary as the dict of its JSON while the stages move to
    fields.
    """

    def to_dict(self) -> dict:
        """The summary as the nested dict written to ``summary.json``."""
        return to_dict(self)

    def __getitem__(self, key: str):
        d = self.to_dict()
        return d[key]

    def get(self, key: str, default=None):
        return self.to_dict().get(key, default)

    def __contains__(self, key) -> bool:
        return key in self.to_dict()

    def __iter__(self):
        return iter(self.to_dict())

    def __len__(self) -> int:
        return len(self.to_dict())

    def keys(self):
        return self.to_dict().keys()

    def items(self):
        return self.to_dict().items()


def quartiles(values) -> dict:
    """Median and quartiles of the finite values, for a summary entry.

    Parameters
    ----------
    values : array_like
        Numbers in any unit; NaN/inf are left out.

    Returns
    -------
    dict
        ``median, q25, q75`` (None when nothing is finite) and ``n`` (finite values counted).

    Examples
    --------
    >>> quartiles([1.0, 2.0, 3.0, float("nan")])
    {'median': 2.0, 'q25': 1.5, 'q75': 2.5, 'n': 3}
    """
    import numpy as np

    v = np.asarray(values, float)
    v = v[np.isfinite(v)]
    if v.size == 0:
        return {"median": None, "q25": None, "q75": None, "n": 0}
    q25, med, q75 = np.percentile(v, [25, 50, 75])
    return {"median": float(med), "q25": float(q25), "q75": float(q75), "n": int(v.size)}


def median_or_none(values) -> float | None:
    """Median of the finite values, None when there are none.

    Examples
    --------
    >>> median_or_none([3.0, float("nan"), 1.0]), median_or_none([])
    (2.0, None)
    """
    import numpy as np

    v = np.asarray(values, float)
    v = v[np.isfinite(v)]
    return float(np.median(v)) if v.size else None
