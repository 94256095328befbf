"""``total_samples`` is honoured exactly (the last epoch stops part-way), and resume stays exact."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import torch
from safetensors.torch import load_file

import hyperpolicy.distill.train as distill_train
from hyperpolicy.distill.config import DistillConfig
from hyperpolicy.distill.train import _sample_budget, distill

from .conftest import TINY_HD


def test_sample_budget_arithmetic():
    cfg = DistillConfig(data="x", batch_size=1024, total_samples=4096)
    assert _sample_budget(cfg, 10_000) == (1, 9216, 4096)  # was rounded up to a whole epoch (9216)
    assert _sample_budget(DistillConfig(data="x", batch_size=1024, total_samples=20_000), 10_000) == (3, 9216, 1568)
    assert _sample_budget(DistillConfig(data="x", batch_size=1024, epochs=7), 10_000) == (7, 9216, 9216)
    assert _sample_budget(DistillConfig(data="x", batch_size=64, epochs=2), 40) == (2, 40, 40)  # tiny dataset
    # under DDP the last batch keeps a multiple of the world size: every rank gets samples
    assert _sample_budget(DistillConfig(data="x", batch_size=1024, total_samples=4097), 10_000, world=2) == (
        1, 9216, 4096)
    assert _sample_budget(DistillConfig(data="x", batch_size=1024, total_samples=4099), 10_000, world=2) == (
        1, 9216, 4098)


def _last_weights(run: Path) -> dict[str, torch.Tensor]:
    name = (run / "checkpoints" / "last").read_text().strip()
    return load_file(str(run / "checkpoints" / name / "model.safetensors"))


def test_distill_trains_on_exactly_total_samples_and_resumes_exactly(data_dir, tmp_path, monkeypatch):
    seen: list[int] = []
    batch_obs = distill_train.batch_obs

    def counting(data, table, norm, idx):
        seen.append(len(idx))
        return batch_obs(data, table, norm, idx)

    monkeypatch.setattr(distill_train, "batch_obs", counting)
    # 144 transitions, batches of 32: a full epoch is 128 samples; 300 = 128 + 128 + 44 (32 + 12)
    cfg = DistillConfig(data=str(data_dir), student="hyperdistill", batch_size=32, total_samples=300,
                        student_overrides=dict(TINY_HD), checkpoint_every=1)
    lines: list[str] = []
    full = distill(cfg, tmp_path / "full", log=lines.append)
    assert sum(seen) == 300 and seen == [32] * 4 + [32] * 4 + [32, 12]
    assert "300 samples = 3 epochs of 128 samples (the last one stops after 44)" in lines[0]
    rows = [json.loads(x) for x in (full / "metrics.jsonl").read_text().splitlines()]
    assert [r["epoch"] for r in rows] == [1, 2, 3]
    seen.clear()
    part = tmp_path / "part"
    distill(cfg, part, log=lambda s: None, max_epochs=2)
    distill(cfg, part, resume=True, log=lambda s: None)
    assert sum(seen) == 300
    a, b = _last_weights(full), _last_weights(part)
    assert a.keys() == b.keys()
    for k in a:
        assert torch.equal(a[k], b[k]), k


def test_total_samples_must_be_positive():
    with pytest.raises(ValueError, match="total_samples must be positive"):
        DistillConfig(data="x", total_samples=0)
