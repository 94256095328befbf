"""The task-embedding CNN: the plain image BC of issue 11's opening table, as a policy of the same API.

The shared vision encoder (the from-scratch CNN, or the state tokenizer with ``obs: state``) gives one pooled
feature per frame; it is concatenated with the normalised proprio state and a learned embedding of the task, and
an MLP with ReLU turns that into the readout of the usual action head (a chunk of K actions)::

    f = pool(vision(frame))                              (B, D_v)
    e = E[task]                                          (B, task_dim)   one learned row per training task
    z = MLP([f, normalize(state), e])                    (B, hidden)
    chunk = head(z)                                      (B, K, A)

It reads no instruction: a task is a row of ``config.tasks`` (the training data's canonical instructions, set by
the trainer), looked up by the batch's ``task`` (else its ``instruction``). So it cannot follow a paraphrase or
act on a task it was not trained on; both are a ``ValueError`` naming the task.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import torch
from torch import nn

from hyperpolicy.nn import DirectParams
from hyperpolicy.vla.encoders import TextEncoder
from hyperpolicy.vla.policies.common import Batch, VLAPolicy, tasks_of
from hyperpolicy.vla.policies.task_cnn.configuration import TaskCNNConfig


class TaskCNNPolicy(VLAPolicy):
    """Vision encoder's pooled feature + proprio + learned task embedding -> MLP -> action head."""

    name = "task_cnn"
    label = "task-embedding CNN"
    zero_shot = False  # one learned embedding per training task (an unknown task is an error)
    config_class = TaskCNNConfig
    uses_text = False

    def __init__(self, config: TaskCNNConfig, text_encoder: TextEncoder | None = None):
        if not config.tasks:
            raise ValueError("TaskCNNConfig.tasks: empty; the task-embedding CNN needs the list of its tasks (the "
                             "trainer takes them from the dataset)")
        super().__init__(config, text_encoder)
        c = config
        self.task_ids = {t: j for j, t in enumerate(c.tasks)}
        self.task_embedding = nn.Embedding(len(c.tasks), c.task_dim)
        widths = [self.vision.dim + c.state_dim + c.task_dim, *[c.hidden] * c.mlp_layers]
        self.mlp = nn.Sequential(*[m for a, b in zip(widths[:-1], widths[1:]) for m in (nn.Linear(a, b), nn.ReLU())])
        self.action_head = self.make_action_head(c.hidden)
        self.weights = DirectParams(self.action_head.param_shapes)

    @classmethod
    def data_config_fields(cls, tasks: Sequence[str]) -> dict[str, Any]:
        """One embedding row per task of the training data (its canonical instructions)."""
        return {"tasks": tuple(tasks)}

    def task_index(self, batch: Batch) -> torch.Tensor:
        """(B,) row of each sample's task (``task``, else ``instruction``); ``ValueError`` naming an unknown one."""
        names = tasks_of(batch)
        unknown = sorted({t for t in names if t not in self.task_ids})
        if unknown:
            raise ValueError(f"task_cnn: unknown task(s) {unknown}: it knows only its training tasks "
                             f"{list(self.task_ids)} (it reads no instruction, so no paraphrase or new task)")
        return torch.tensor([self.task_ids[t] for t in names], dtype=torch.long, device=self.state_mean.device)

    def embed(self, batch: Batch) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        _, pooled = self.encode(batch)  # (B, D_v)
        x = torch.cat([pooled, self.state(batch), self.task_embedding(self.task_index(batch))], dim=-1)
        return self.mlp(x), self.weights.params()  # (B, hidden), the action head's tensors
