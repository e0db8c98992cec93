"""Stochastic-model layer: q-Gaussians, the fits of the mean lines, the gamma scaling and
the CPDs, the TransitionKernel, and the Chapman-Kolmogorov and master-equation
propagators.

Modules, each importing only those before it: ``qgaussian`` (Eq. 11 and its fit),
``statistics`` (fits of one or several steps), ``kernel`` (TransitionKernel, fit_kernel),
``grid`` (bin grids and the dense / FFT transfer of one step), ``propagators``
(ChapmanKolmogorov, MasterEquation), ``paths`` (predictions along compression paths).
"""

from .qgaussian import (NU_GAUSS, QFit, fit_q_gaussian, nu_from_q, q_from_nu, q_gaussian,
                        std_cdf, std_int_cdf0, std_logpdf, std_partial_mean,
                        std_positive_part_mean, std_ppf)
from .statistics import (Collapse, CPDFit, MeanLineFit, ScalingFit, as_transitions, collapse,
                         fit_cpd, fit_mean_lines, fit_scaling, scaled_residuals,
                         synthetic_transitions)
from .kernel import Branch, KernelFit, KernelFitReport, TransitionKernel, fit_kernel
from .grid import histogram_masses, mass_above, positive_moment, to_density, uniform_grid
from .propagators import (ChapmanKolmogorov, MasterEquation, Propagated, Propagator,
                          rescale_matrix)
from .paths import (PathPrediction, PdfComparison, StepPrediction, compare_pdfs,
                    monte_carlo_path, predict_step, pressure_from_moment, propagate_path)

__all__ = ["NU_GAUSS", "QFit", "fit_q_gaussian", "nu_from_q", "q_from_nu", "q_gaussian",
           "std_cdf", "std_int_cdf0", "std_logpdf", "std_partial_mean",
           "std_positive_part_mean", "std_ppf",
           "Collapse", "CPDFit", "MeanLineFit", "ScalingFit", "as_transitions", "collapse",
           "fit_cpd",
           "fit_mean_lines", "fit_scaling", "scaled_residuals", "synthetic_transitions",
           "Branch", "KernelFit", "KernelFitReport", "TransitionKernel", "fit_kernel",
           "ChapmanKolmogorov", "MasterEquation", "PathPrediction", "PdfComparison",
           "Propagated", "Propagator", "StepPrediction", "rescale_matrix", "compare_pdfs",
           "histogram_masses", "mass_above",
           "monte_carlo_path", "positive_moment", "predict_step", "pressure_from_moment",
           "propagate_path", "to_density", "uniform_grid"]
