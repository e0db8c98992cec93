"""Stochastic-model layer: q-Gaussians, the fits of the mean lines, the gamma scaling and
the CPDs, the TransitionKernel, and the Chapman-Kolmogorov and master-equation
propagators."""

from .kernel import TransitionKernel, nu_from_q, q_from_nu, q_gaussian
from .statistics import (CPDFit, KernelFitReport, MeanLineFit, QFit, ScalingFit, collapse,
                         fit_cpd, fit_kernel, fit_mean_lines, fit_q_gaussian, fit_scaling,
                         scaled_residuals, synthetic_transitions)
from .propagators import (ChapmanKolmogorov, MasterEquation, PathPrediction, PdfComparison,
                          Propagated, compare_pdfs, histogram_masses, mass_above,
                          monte_carlo_path, positive_moment, predict_step,
                          pressure_from_moment, propagate_path, to_density, uniform_grid)

__all__ = ["TransitionKernel", "nu_from_q", "q_from_nu", "q_gaussian", "CPDFit",
           "KernelFitReport", "MeanLineFit", "QFit", "ScalingFit", "collapse", "fit_cpd",
           "fit_kernel", "fit_mean_lines", "fit_q_gaussian", "fit_scaling",
           "scaled_residuals", "synthetic_transitions", "ChapmanKolmogorov", "MasterEquation",
           "PathPrediction", "PdfComparison", "Propagated", "compare_pdfs",
           "histogram_masses", "mass_above", "monte_carlo_path", "positive_moment",
           "predict_step", "pressure_from_moment", "propagate_path", "to_density",
           "uniform_grid"]
