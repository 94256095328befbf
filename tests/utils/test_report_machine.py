"""The bench reports print the machine they ran on from its record, with nothing written down by hand."""

from __future__ import annotations

from hyperpolicy.bench import data as bench_data
from hyperpolicy.bench import modumorph as bench_modumorph
from hyperpolicy.utils.machine import machine_markdown, start_machine_record

FAKE_GL = {"mujoco_gl": "osmesa", "renderer": "FakeGL 9", "vendor": "test", "version": "1.0"}


def _machine(**extra):
    m = start_machine_record()
    m["loadavg_end"] = [3.25, 0.0, 0.0]
    m.update(extra)
    return m


def test_bench_data_report_states_the_recorded_machine_and_renderer(tmp_path):
    machine = _machine(gl=FAKE_GL)
    results = {
        "command": "hyperpolicy bench data --json x.json", "date": "2026-12-15", "machine": machine,
        "collection": [{"image_size": 64, "tasks": ["reach-v3"], "episodes": 1, "frames": 10, "seconds": 1.0,
                        "episodes_per_min": 60.0, "frames_per_s": 10.0, "dataset_mb": 0.1,
                        "dir": "(temporary) collect_64"}],
        "loader": {"dataset": "(temporary) collect_64", "frames": 10, "batch_size": 4, "chunk_size": 2,
                   "open_s": 0.1, "preload_s": 0.1,
                   "samples_per_s": {"per_item_cold": 1.0, "batched_cold": 2.0, "batched_warm": 3.0}},
        "expert_success": {"reach-v3": {"episodes": 1, "successes": 1, "success_rate": 1.0, "steps_per_s": 5.0}},
    }
    bench_data.write_docs(results, tmp_path)
    text = (tmp_path / "data.md").read_text()
    assert f"Machine: {machine_markdown(machine)}." in text
    assert "MUJOCO_GL=osmesa on FakeGL 9" in text and "3.25 at end" in text
    assert "llvmpipe" not in text


def test_bench_modumorph_report_states_the_recorded_machine():
    machine = _machine()
    sr = (1.0, 0.5)
    row = {k: sr for k in ("train", "test", "variants_joint_range", "variants_gear", "sr_robots")}
    payload = {
        "command": "hyperpolicy bench modumorph --json x.json", "date": "2026-12-15", "machine": machine,
        "total_minutes": 1.0,
        "settings": {"train_robots": 2, "test_robots": 2, "variants": {"joint_range": 8, "gear": 8},
                     "steps_per_run": 1000, "seeds": 1, "preset": "cpu", "ppo_epochs": 1, "target_kl": 0.05,
                     "episode_length": 10, "sr_fair_steps_per_robot": 500},
        "summary": {"modumorph": row}, "sr_mlp_summary": None, "results": {"sr_mlp": {}},
    }
    text = bench_modumorph._markdown(payload, ["modumorph"])
    assert f"Machine: {machine_markdown(machine)}." in text
    assert "2-core" not in text
