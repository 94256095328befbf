"""Analysis of trained runs: learning curves, rendered rollouts and joint action correlations.

- :mod:`hyperpolicy.analysis.curves`: read ``RUN/metrics.jsonl``, pool seeds by label, plot mean ± std
  over seeds (``hyperpolicy plot``).
- :mod:`hyperpolicy.analysis.rollout`: run a trained policy on one robot in ``LocomotionEnv`` and record
  actions, rewards and frames; write GIF/MP4 animations (``hyperpolicy render-rollout``).
- :mod:`hyperpolicy.analysis.actions`: Pearson correlation between the actuated joints' actions over
  a rollout, drawn as a heatmap (thesis Fig. 6.10; ``hyperpolicy analyze actions``).

Every writer goes through :func:`hyperpolicy.utils.io.atomic_path`; plots use matplotlib's Agg canvas
directly (no pyplot state), so these functions are safe to call from a benchmark script.
"""
