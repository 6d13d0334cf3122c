"""What every stage shares: the run context (params, folders), saving figures, and the check
that an upstream result was made from the same params (nothing stale)."""
from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass
from pathlib import Path

from ..chain import select_steps, stage_dirs
from ..errors import StaleError
from ..io import provenance, read_json, read_provenance, save_figure
from ..params import Params, load

__all__ = ["Context", "context", "upstream", "SHAPED_BY", "sections_hash", "check_fresh"]

_S01 = ("source", "seed", "twin.image_size", "twin.refraction", "twin.supersample",
        "twin.lens_seed", "twin.window", "twin.calibration", "calibration")
_S02 = _S01 + ("twin.dewarp", "dewarp")
_S03 = _S02 + ("twin.laser", "foil")
_S04 = _S03 + ("condition", "fluid", "stereo_fps", "twin.fast_image_size", "twin.bubbles",
               "aero", "cavities")
_S05 = _S04 + ("bubbles",)
_S06 = _S05 + ("rp",)

#: The params (dotted sections or keys) that shape each notebook's results: its own and those of
#: every stage upstream of it. A result records their hashes; a reader recomputes and compares.
SHAPED_BY: dict[str, tuple[str, ...]] = {"01": _S01, "02": _S02, "03": _S03, "04": _S04,
                                         "05": _S05, "06": _S06}

_NOTEBOOK_NAMES = {"01": "calibration", "02": "dewarp residuals", "03": "foil cloud",
                   "04": "chordwise distributions", "05": "time-resolved bubbles",
                   "06": "Rayleigh-Plesset comparison"}


def _value(d: dict, dotted: str):
    for part in dotted.split("."):
        d = d[part]
    return d


def sections_hash(params: Params, keys) -> dict:
    """sha256 of each params section in ``keys`` (dotted: ``twin.laser``) and of all of them.

    Returns
    -------
    dict
        ``{"sha256": <hash of all>, "sections": {key: <16-hex hash>}}``; values only, so the same
        params in another file (or with other comments) hash the same.
    """
    d = params.to_dict()
    parts = {k: hashlib.sha256(json.dumps(_value(d, k), sort_keys=True, default=str).encode())
             .hexdigest()[:16] for k in keys}
    total = hashlib.sha256(json.dumps(parts, sort_keys=True).encode()).hexdigest()
    return {"sha256": total, "sections": parts}


def _stage_key(stage: str | None) -> str | None:
    key = (stage or "")[:2]
    return key if key in SHAPED_BY else None


@dataclass(frozen=True)
class Context:
    """A stage's view of its run: the params and the run folder's data/, figures/, twin/."""

    params: Params
    run: Path
    data: Path
    figures: Path
    twin: Path

    def save(self, fig, name: str) -> list[Path]:
        """Save a figure as figures/<name>.<fmt> for every format in ``output.figure_formats``,
        and record its :func:`cavilib.figcheck.check_figure` in ``figures/figure_checks.json``."""
        out = self.params.output
        paths = save_figure(fig, self.figures / name, formats=out.figure_formats, dpi=out.dpi)
        # the figure check (labels with units, no overlaps, no placeholders at paper scale)
        from ..figcheck import is_paper_scale, record_check
        record_check(fig, self.figures, name, paper_scale=is_paper_scale(self.params))
        return paths

    def provenance(self, stage: str, inputs=(), **extra) -> dict:
        """The provenance block of ``stage``'s results, with the hashes of the params sections
        that shaped them (``params_sections``, checked by :func:`check_fresh` downstream)."""
        key = _stage_key(stage)
        if key is not None:
            extra["params_sections"] = {"notebook": key, **sections_hash(self.params, SHAPED_BY[key])}
        return provenance(self.params, inputs=inputs, stage=stage, extra=extra or None)

    def compare_params(self) -> list[Params]:
        """The params of the other conditions named in ``compare`` (paths relative to this file)."""
        base = Path(self.params.path).resolve().parent if self.params.path else Path.cwd()
        return [load(base / c) for c in self.params.compare]


def context(params_or_path, runs_dir: str | None = None) -> Context:
    """Build the context from a params object or file; ``runs_dir`` overrides the runs folder."""
    p = params_or_path if isinstance(params_or_path, Params) else load(params_or_path)
    d = stage_dirs(p.run_dir(runs_dir or None))
    return Context(p, d["run"], d["data"], d["figures"], d["twin"])


def check_fresh(ctx: Context, path, producer: str) -> None:
    """Refuse an upstream result made from other params than the run's.

    Parameters
    ----------
    ctx : Context
    path : path
        The upstream result (JSON, .npz, Parquet or CSV) about to be read.
    producer : str
        The notebook that writes it, e.g. ``"01"``.

    Raises
    ------
    StaleError
        (a ChainError) naming the file, the params sections that changed and the rerun that
        brings it up to date. A result without the record (written by an older cavilib) passes.
    """
    prov = read_provenance(path)
    rec = (prov or {}).get("params_sections")
    if not isinstance(rec, dict) or "sha256" not in rec:
        return
    now = sections_hash(ctx.params, SHAPED_BY[producer])
    if now["sha256"] == rec["sha256"]:
        return
    old = rec.get("sections") or {}
    changed = [k for k in SHAPED_BY[producer] if old.get(k) != now["sections"][k]]
    p = ctx.params
    steps = [s.key for s in select_steps(condition=p.condition.name)]
    last = steps[-1] if steps else "06"
    only = producer if last == producer else f"{producer}-{last}"
    where = f"cavilib run {p.path} --only {only}" if p.path else f"--only {only}"
    raise StaleError(f"{path}: made by notebook {producer} ({_NOTEBOOK_NAMES[producer]}) from other "
                     f"params (changed since: {', '.join(f'`{k}`' for k in changed) or 'unknown'}); "
                     f"rerun notebook {producer} and the ones after it ({where})")


def upstream(ctx: Context, name: str, notebook: str) -> dict:
    """Read an upstream JSON result; missing means the upstream notebook has not run; made from
    other params is a :class:`~cavilib.errors.StaleError` (see :func:`check_fresh`)."""
    doc = read_json(ctx.data / name, what=f"{name} (written by {notebook})",
                    produced_by=f"{notebook} for condition {ctx.params.condition.name}")
    producer = "".join(ch for ch in str(notebook) if ch.isdigit())[:2]
    if producer in SHAPED_BY:
        check_fresh(ctx, ctx.data / name, producer)
    return doc
