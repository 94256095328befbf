"""HyperDistill (thesis ch. 7): distil a Transformer teacher into a hypernetwork that generates a
compact MLP per robot, then deploy that MLP alone.

- :mod:`~hyperpolicy.distill.pd`: PD robots (mutants of the training robots)
- :mod:`~hyperpolicy.distill.dataset`, :mod:`~hyperpolicy.distill.collect`: chunked teacher data
- :mod:`~hyperpolicy.distill.students`: the students (registered policies' actors) and the KL loss
- :mod:`~hyperpolicy.distill.train`: the distillation loop (DDP under torchrun)
- :mod:`~hyperpolicy.distill.evaluate`: returns in simulation (specialists run in numpy)
- :mod:`~hyperpolicy.distill.export`: generate once, write npz / safetensors / onnx
- :mod:`hyperpolicy.runtime`: the numpy-only specialist runtime
"""
