"""The classical wing of :mod:`stereo_edu.nn`: differentiable twins of the classical aggregations.

:mod:`.aggregate` holds the box and guided filters of :mod:`stereo_edu.ref.classical.aggregate` in
torch, batched, for the networks that train through a fixed filter (architecture A of Figure 1);
:mod:`.sgm` holds SGM, differentiable in its cost and in per-pixel penalties, through which
``bench/learn_penalties.py`` trains the penalty network of ``sgm-learned``.
"""
