"""Report writers of a study analysis: Table 2 as Markdown, CSV and JSON, and run time.

:func:`write_table2` writes ``<stem>.md``, ``<stem>.csv``, ``analysis.json`` and
``timing.md``; each writer is also callable alone (:func:`write_table2_markdown`,
:func:`write_table2_csv`, :func:`write_analysis_json`, :func:`write_timing`).  The
Markdown sections are built in :mod:`granstoch.study.report_md`.
"""

from __future__ import annotations

import csv
import dataclasses
import enum
import io
import json
import os
from typing import Any, List, Optional

import numpy as np

from ..fileio import atomic_write_text
from .design import PAPER_AMPLITUDES, PAPER_Q
from .report_md import completeness_of, table2_checks, table2_markdown

__all__ = ["Table2Files", "table2_checks", "table2_rows", "analysis_summary",
           "write_table2", "write_table2_markdown", "write_table2_csv",
           "write_analysis_json", "write_timing", "timing_markdown"]

#: Columns of ``table2.csv``: ``paper`` is the value of Saitoh, Magnanimo and Luding.
CSV_COLUMNS = ("label", "scene", "quantity", "estimator", "value", "ci_low", "ci_high",
               "n_samples", "paper")


@dataclasses.dataclass(frozen=True)
class Table2Files:
    """Paths written by :func:`write_table2` (``files["md"]`` still works)."""

    md: str
    csv: str
    json: str
    timing: str

    def __getitem__(self, name: str) -> str:
        return getattr(self, name)

    def keys(self) -> List[str]:
        """The file kinds: md, csv, json, timing."""
        return [f.name for f in dataclasses.fields(self)]


def _q_rows(label: str, name: str, sa: Any) -> List[list]:
    rows = []
    paper = PAPER_Q.get(name)
    for i, b in enumerate(("c", "v")):
        e = sa.estimates[b]
        pv = paper[i] if paper else ""
        h = e.headline
        rows.append([label, name, "q_" + b, "headline: per-step fits, mean over samples",
                     h.mean, h.ci[0], h.ci[1], h.n, pv])
        rows.append([label, name, "V_" + b, "headline: per-step fits, mean over samples",
                     e.headline_V.mean, e.headline_V.ci[0], e.headline_V.ci[1],
                     e.headline_V.n, ""])
        for est, fit, summ in (("shape pool", e.shape_pool, e.shape_pool_samples),
                               ("paper's pool of Xi/gamma", e.paper_pool,
                                e.paper_pool_samples)):
            rows.append([label, name, "q_" + b, est, fit.q if fit else "", summ.ci[0],
                         summ.ci[1], summ.n, pv])
        rows.append([label, name, "collapse_p_" + b, e.collapse.test, e.collapse.p_value,
                     "", "", e.headline.n, ""])
    return rows


def table2_rows(analysis: Any) -> List[list]:
    """Rows of ``table2.csv`` (first row: :data:`CSV_COLUMNS`).

    One row per scene, quantity and estimator: q_s and V_s (headline), q_s of the shape
    pool and of the paper's pool, the collapse test's p-value, the Eq. 7 amplitudes, B_a,
    phi_J and A; ``paper`` holds the paper's value where it gives one.
    """
    label = analysis["label"]
    rows: List[list] = [list(CSV_COLUMNS)]
    for name, sa in analysis["scenes"].items():
        rows.extend(_q_rows(label, name, sa))
        for k in ("A_c", "B_c", "B_v", "B_a", "V_c", "V_v", "A_v"):
            ci = sa.scaling[k + "_ci"]
            rows.append([label, name, k, "Eq. 7, all samples pooled", sa.scaling[k], ci[0],
                         ci[1], len(sa.scaling_per_sample),
                         PAPER_AMPLITUDES.get(name, {}).get(k, "")])
        for k in ("phi_j", "A"):
            ci = sa.jamming[k + "_ci"]
            rows.append([label, name, k, "mean over sample paths", sa.jamming[k], ci[0],
                         ci[1], sa.jamming["n_samples"], ""])
    return rows


def analysis_summary(analysis: Any, completeness: Optional[dict] = None) -> dict:
    """JSON-able summary: label, design, analysis config, completeness, scenes, checks."""
    return {"label": analysis["label"], "design": analysis["design"].to_dict(),
            "analysis_config": analysis["config"].to_dict(),
            "completeness": completeness_of(analysis, completeness),
            "scenes": {n: sa.summary() for n, sa in analysis["scenes"].items()},
            "checks": table2_checks(analysis), "timing": analysis["timing"],
            "task_wall_s": analysis["task_wall_s"]}


def timing_markdown(analysis: Any) -> str:
    """Run time per stage (summed over tasks) and task wall time by kind, as Markdown."""
    t = analysis["timing"]
    lines = [f"# Run time per stage ({analysis['label']} run)", "",
             "| stage | seconds (summed over tasks) |", "|---|---|"]
    for k in ("prepare_s", "compress_s", "triangulate_s", "fit_s"):
        lines.append(f"| {k[:-2]} | {t.get(k, 0.0):.1f} |")
    lines.append(f"| total of stages | {sum(t.values()):.1f} |")
    lines += ["", "Task wall time by kind (includes serialisation):", ""]
    lines += [f"- {k}: {v:.1f} s" for k, v in analysis["task_wall_s"].items()]
    return "\n".join(lines) + "\n"


def write_table2_markdown(analysis: Any, path: str,
                          completeness: Optional[dict] = None) -> str:
    """Write Table 2 as Markdown to ``path`` (atomically); returns the path."""
    atomic_write_text(path, table2_markdown(analysis, completeness))
    return path


def write_table2_csv(analysis: Any, path: str) -> str:
    """Write :func:`table2_rows` as CSV to ``path`` (atomically); returns the path."""
    buf = io.StringIO()
    csv.writer(buf).writerows(table2_rows(analysis))
    atomic_write_text(path, buf.getvalue())
    return path


def write_analysis_json(analysis: Any, path: str,
                        completeness: Optional[dict] = None) -> str:
    """Write :func:`analysis_summary` as JSON to ``path`` (atomically); returns the path."""
    atomic_write_text(path, json.dumps(analysis_summary(analysis, completeness), indent=1,
                                       default=_json_default))
    return path


def write_timing(analysis: Any, path: str) -> str:
    """Write :func:`timing_markdown` to ``path`` (atomically); returns the path."""
    atomic_write_text(path, timing_markdown(analysis))
    return path


def write_table2(analysis: Any, outdir: Any, *, stem: str = "table2",
                 completeness: Optional[dict] = None) -> Table2Files:
    """Write ``<stem>.md``, ``<stem>.csv``, ``analysis.json`` and ``timing.md`` to outdir.

    Parameters
    ----------
    analysis : StudyAnalysis
        From :func:`granstoch.study.analyse_store`.
    outdir : str or os.PathLike
        Created if missing.
    stem : str
        Base name of the Markdown and CSV files.
    completeness : dict, optional
        ``{"complete": bool, "expected": int, "present": int, "missing": {...}}`` (e.g.
        from the workflow's completeness check); default the analysis' own count of the
        design's tasks in the store.  An incomplete run says INCOMPLETE in the header.

    Returns
    -------
    Table2Files
        The paths (``files["md"]`` etc. still work).
    """
    outdir = os.fspath(outdir)
    os.makedirs(outdir, exist_ok=True)
    j = os.path.join
    return Table2Files(
        md=write_table2_markdown(analysis, j(outdir, stem + ".md"), completeness),
        csv=write_table2_csv(analysis, j(outdir, stem + ".csv")),
        json=write_analysis_json(analysis, j(outdir, "analysis.json"), completeness),
        timing=write_timing(analysis, j(outdir, "timing.md")))


def _json_default(o: Any) -> Any:
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, enum.Enum):
        return o.name
    if dataclasses.is_dataclass(o):
        return {k: v for k, v in dataclasses.asdict(o).items() if not isinstance(v, np.ndarray)}
    if isinstance(o, tuple):
        return list(o)
    return str(o)

