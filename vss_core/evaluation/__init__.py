"""Evaluation and reports: a built corpus in, figures, tables and pictures out.

Takes a corpus version and gives the leave-one-sentence-out comparison of the
selection methods, the Markdown build report and corpus summary, and the build's
pictures.

Modules: :mod:`~vss_core.evaluation.evaluate` (``vss evaluate``),
:mod:`~vss_core.evaluation.report` (text summaries), :mod:`~vss_core.evaluation.pictures`
(explained variance, transition heatmap).
"""
