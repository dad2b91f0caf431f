"""The budgeted offline strategy, ``optimal``: the keyframes that explain the whole log best.

akfs-log runs on recorded logs, so it can see every frame before choosing. The cost of explaining
frame ``i`` from keyframe ``j`` is the paper's own measure, per pixel at an analysis scale:
``alpha |I_i - I^_j| + beta (1 - SSIM) / 2`` where the warp of ``j`` covers the pixel, and
``uncovered`` where it does not. A dropped frame between keyframes ``a`` and ``b`` is explained,
pixel by pixel, by the nearer of the two in time where both see the pixel and by the one that does
elsewhere (so the *union* of their coverage counts, not each one alone); its cost is the mean over
the image. ``eval`` predicts dropped frames by the same rule (docs/EVALUATION.md). The plan
minimises the total cost of every dropped frame plus ``price`` per keyframe, with no gap longer
than ``max_gap_frames``:

* Pass 1 (:class:`~.table.CostTable`) streams the frames once and keeps only the band costs:
  for every pair ``a < b`` at most ``L = max_gap_frames`` apart, the summed cost of the frames
  between them, plus the one-sided costs at the two ends of the log. Memory: ``O(N L)`` numbers and
  ``O(L^2)`` cost maps in flight, never an ``N x K`` table.
* The programme (:func:`~.programme.plan`) is a dynamic programme over the sequence with the penalty
  ``price`` (a Lagrangian relaxation of the count). For a budget of exactly ``K`` keyframes the
  penalty is searched by bisection; when no penalty gives ``K`` exactly (the count jumps), the
  nearest plan is completed by the cheapest insertions or removals, so the count is always ``K``.
* Pass 2 (:meth:`~.selector.OptimalSelector.update`) replays the plan frame by frame: each frame
  is compared with the last keyframe (error, mask) so the outputs carry the same channels as the
  paper's rule.

The package, one stage a module (each imports only those before it):
:mod:`.analysis` (frames at the analysis scale), :mod:`.scoring` (the numba pair kernels),
:mod:`.table` (pass 1's band costs), :mod:`.programme` (the dynamic programme and exact budgets),
:mod:`.selector` (:class:`~.selector.OptimalSelector`). docs/EVALUATION.md has the figures that
chose the defaults.
"""
