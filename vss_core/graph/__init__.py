"""Graph: the transition matrix in, a unit graph and unit selection out (section 3.3-3.4).

Takes the phone intervals and ``P`` and gives dynamic-phoneme units (phone centre to
phone centre), the best stitch between every pair of units, pruned, and the searches
over it: Viterbi and the greedy / random baselines.

Modules: :mod:`~vss_core.graph.units` (the unit table), :mod:`~vss_core.graph.edges`
(best stitches and pruning; the dense graph, for inspection and as a reference),
:mod:`~vss_core.graph.csr` (the sparse graph's compressed rows),
:mod:`~vss_core.graph.sparse` (building it: the K best per unit and class, kept both
ways), :mod:`~vss_core.graph.selection` (Viterbi and baselines on a dense matrix),
:mod:`~vss_core.graph.search` (Viterbi on the sparse graph: what synthesis runs),
:mod:`~vss_core.graph.store` (how the ``graph`` stage is stored).
"""
