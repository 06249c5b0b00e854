"""Evaluation and reports: a built corpus in, figures, tables and pictures out.

Takes a corpus version and gives the held-out (test split) comparison of the selection
methods, the Markdown build report and corpus summary, and the build's pictures.

Modules: :mod:`~vss_core.evaluation.protocol` (the tuning/test split, folds, bootstrap
intervals), :mod:`~vss_core.evaluation.tuning` (the build's choice of target cost),
:mod:`~vss_core.evaluation.evaluate` (``vss evaluate``),
:mod:`~vss_core.evaluation.report` (text summaries), :mod:`~vss_core.evaluation.pictures`
(explained variance, transition heatmap).
"""
