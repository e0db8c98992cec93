"""Study layer: the design of Saitoh, Magnanimo and Luding's study (scenes, distances from
jamming, compression steps, samples), its task functions, the analysis of a store and
the Table 2 report writers."""

from .design import (DELTAS, DPHIS, FULL_SAMPLES, PAPER_AMPLITUDES, PAPER_JAMMING, PAPER_Q,
                     SEED_AMPLITUDES, SEED_JAMMING, SEED_Q, SaitohDesign, SeedDesign,  # noqa: F401 (old names)
                     run_design)
from .pipeline import compress_task, pipeline_task, prepare_task
from .config import AnalysisConfig
from .steps import StepKey, StepRecord
from .selection import Selection, select_steps
from .estimators import (BranchEstimates, CollapseDiagnostic, SampleSummary,
                         collapse_diagnostic, estimate_branch, summarise_samples)
from .analysis import SceneAnalysis, StudyAnalysis, analyse_store
from .report import Table2Files, table2_checks, write_table2

# SeedDesign, SEED_Q, SEED_AMPLITUDES, SEED_JAMMING: old names ("seed" meant the paper),
# importable but not in __all__ (the documented names are SaitohDesign and PAPER_*)
__all__ = ["DELTAS", "DPHIS",
           "compress_task", "pipeline_task", "prepare_task", "run_design", "SceneAnalysis",
           "analyse_store", "table2_checks", "write_table2",
           "SaitohDesign", "PAPER_Q", "PAPER_AMPLITUDES", "PAPER_JAMMING", "FULL_SAMPLES",
           # analysis (h-analysis)
           "AnalysisConfig", "StepKey", "StepRecord", "Selection", "select_steps",
           "BranchEstimates", "CollapseDiagnostic", "SampleSummary", "collapse_diagnostic",
           "estimate_branch", "summarise_samples", "StudyAnalysis", "Table2Files"]
