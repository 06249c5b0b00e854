"""Graph: the transition matrix in, a unit graph and unit selection out (section 3.3-3.4).

Takes the phone intervals and ``P`` and gives dynamic-phoneme units (phone centre to
phone centre), the best stitch between every pair of units, pruned, and the searches
over it: Viterbi and the greedy / random baselines.

Modules: :mod:`~vss_core.graph.units` (the unit table), :mod:`~vss_core.graph.edges`
(best stitches and pruning), :mod:`~vss_core.graph.selection` (Viterbi and baselines),
:mod:`~vss_core.graph.store` (how the ``graph`` stage is stored).
"""
