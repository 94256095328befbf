"""Vision-language-action policies for language-conditioned manipulation (thesis ch. 8, HyperVLA).

- :mod:`hyperpolicy.vla.encoders`: frozen text encoders (MiniLM, T5 from a local folder), vision
  encoders (from-scratch CNN and ViT, DINOv2 from a local folder), image ops, the proprio token;
- :mod:`hyperpolicy.vla.policies`: ``hypervla``, ``monolithic`` and ``base``, each in its own folder
  with LeRobot's policy API.

Floor 6 (docs/design.md): imports ``nn``, ``envs``, ``data``, ``runs``, ``utils`` and the keys.
Shapes: B batch, T instruction tokens, N image tokens, K chunk length, A action width, S state width,
D width, P generated parameters.
"""
