"""What every stage shares: the run context (params, folders) and saving figures."""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from ..chain import stage_dirs
from ..io import provenance, read_json, save_figure
from ..params import Params, load

__all__ = ["Context", "context", "upstream"]


@dataclass(frozen=True)
class Context:
    """A stage's view of its run: the params and the run folder's data/, figures/, twin/."""

    params: Params
    run: Path
    data: Path
    figures: Path
    twin: Path

    def save(self, fig, name: str) -> list[Path]:
        """Save a figure as figures/<name>.<fmt> for every format in ``output.figure_formats``."""
        out = self.params.output
        return save_figure(fig, self.figures / name, formats=out.figure_formats, dpi=out.dpi)

    def provenance(self, stage: str, inputs=(), **extra) -> dict:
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


def upstream(ctx: Context, name: str, notebook: str) -> dict:
    """Read an upstream JSON result; missing means the upstream notebook has not run."""
    return read_json(ctx.data / name, what=f"{name} (written by {notebook})",
                     produced_by=f"{notebook} for condition {ctx.params.condition.name}")
