"""``hyperpolicy bench hyperlora`` end to end at a tiny scale (one source, one adaptation and one unseen task, tiny
models made here): what it writes, how a rerun reuses every step, and refusals of bad settings."""

from __future__ import annotations

import json

import pytest

from hyperpolicy.bench.hyperlora import LABELS, METHODS
from hyperpolicy.cli import main
from hyperpolicy.envs.manipulation.splits import load_split
from vla.vla_data import TINY

SIZE = 16
SPLIT = {"name": "tiny", "source": ["reach-v3"], "adaptation": ["button-press-v3"], "unseen": ["handle-press-v3"],
         "rule": "test"}


@pytest.fixture(scope="module")
def bench(bench_tmp):
    tmp, text = bench_tmp, bench_tmp / "tiny_bert"
    (tmp / "split.json").write_text(json.dumps(SPLIT))
    overrides = {"source": {**TINY["monolithic"], "layers": 2, "text_encoder": str(text)},
                 "hyperlora": {"hn_dim": 16, "hn_layers": 1, "hn_heads": 2, "hn_mlp": 32}, "mt-lora": {"rank": 2}}
    argv = ["bench", "hyperlora", "--split", str(tmp / "split.json"), "--source-episodes", "1", "--source-steps", "2",
            "--shots", "1", "--seeds", "1", "--steps", "2", "--batch-size", "4", "--image-size", str(SIZE),
            "--forgetting-tasks", "1", "--eval-episodes", "1", "--eval-max-steps", "5", "--workers", "1",
            "--collect-workers", "1", "--policy-overrides", json.dumps(overrides), "--work", str(tmp / "work"),
            "--docs", str(tmp / "docs"), "--json", str(tmp / "out.json"), "--no-progress"]
    assert main(argv) == 0
    return tmp, argv, json.loads((tmp / "out.json").read_text())


@pytest.fixture(scope="module")
def state_bench(bench):
    """The same tiny benchmark with ``--obs state`` in its own work folder, written as ``--name hyperlora_state``."""
    tmp, argv, _ = bench
    argv = [*argv, "--obs", "state", "--name", "hyperlora_state"]
    for flag, value in (("--work", tmp / "work_state"), ("--json", tmp / "out_state.json")):
        argv[argv.index(flag) + 1] = str(value)
    assert main(argv) == 0
    return tmp, argv, json.loads((tmp / "out_state.json").read_text())


def test_a_state_obs_run_adapts_a_state_source_and_records_obs(state_bench, capsys):
    tmp, argv, payload = state_bench
    work = tmp / "work_state"
    assert payload["settings"]["obs"] == "state" and json.loads((work / "settings.json").read_text())["obs"] == "state"
    assert "--obs state" in payload["command"] and "--name hyperlora_state" in payload["command"]
    md = (tmp / "docs" / "hyperlora_state.md").read_text()
    assert f"Produced by `{payload['command']}`" in md and "39-D state instead of the camera frame" in md
    assert "![success by K](hyperlora_state.png)" in md and (tmp / "docs" / "hyperlora_state.png").is_file()
    assert json.loads((tmp / "docs" / "hyperlora_state.json").read_text()) == payload
    assert json.loads((tmp / "docs" / "hyperlora.json").read_text())["settings"]["obs"] == "image"  # kept
    src = json.loads((work / "runs" / "source" / "config.json").read_text())
    assert src["policy_config"]["obs"] == "state" and src["ema_decay"] == 0.999  # the preset's, for the source
    for m in METHODS:
        (run,) = payload["results"][m]["runs"].values()
        assert run["steps"] == 2 and 0 <= run["adaptation"] <= 1
        cfg = json.loads((work / "runs" / f"{m}_k1_s0" / "config.json").read_text())
        start = "init_from" if m == "full-ft" else "pretrained"
        assert cfg["policy_config"]["obs"] == "state" and cfg[start] == str(work / "runs" / "source")
        assert cfg["ema_decay"] == payload["settings"]["ema_decay"] == 0.99  # --ema-decay's default
    # image and state runs never share a work folder, and a source VLA trained on the other observations is refused
    mixed = [*argv]
    mixed[mixed.index("--obs") + 1] = "image"
    capsys.readouterr()
    assert main(mixed) == 2 and 'obs: "state" there, "image" now' in capsys.readouterr().err
    other = [*argv, "--source", str(tmp / "work" / "runs" / "source")]
    other[other.index("--work") + 1] = str(tmp / "work_other")
    assert main(other) == 2
    err = capsys.readouterr().err
    assert "policy_config.obs is 'image', but --obs is 'state'" in err and "Traceback" not in err


def test_it_writes_json_markdown_and_plot_for_every_method_and_group(bench):
    tmp, _, payload = bench
    res = payload["results"]
    assert payload["settings"]["tasks"]["adaptation"] == ["button-press-v3"]
    assert payload["command"].startswith("hyperpolicy bench hyperlora --work")
    assert res["source"]["step"] == 2 and all(0 <= res["source"][g] <= 1 for g in ("adaptation", "unseen", "source"))
    md = (tmp / "docs" / "hyperlora.md").read_text()
    assert payload["command"] in md
    for m in METHODS:
        (run,) = res[m]["runs"].values()
        assert run["steps"] == 2 and run["train_seconds"] > 0 and 0 <= run["adaptation"] <= 1
        assert (run["unseen"] is None) == (m == "st-lora") and (run["source"] is None) == (m == "st-lora")
        c = res[m]["cost"]
        assert c["trainable_params"] > 0 and set(c["adapter_bytes"]) == {"1", "10", "30", "100"}
        assert f"| {LABELS[m]} | 1 |" in md
    mem = {m: res[m]["cost"]["adapter_bytes"] for m in METHODS}
    # full fine-tuning: every weight of the source trained (from its EMA weights), one whole copy for all tasks
    ft = res["full-ft"]["cost"]
    assert ft["trainable_params"] == ft["total_params"] > res["mt-lora"]["cost"]["trainable_params"]
    assert mem["full-ft"]["100"] == mem["full-ft"]["1"] == 4 * ft["total_params"]
    cfg = json.loads((tmp / "work" / "runs" / "full-ft_k1_s0" / "config.json").read_text())
    assert cfg["policy"] == "monolithic" and cfg["init_from"] == str(tmp / "work" / "runs" / "source")
    assert cfg["pretrained"] is None and cfg["lr"] == payload["settings"]["full_ft_lr"] == 3e-4
    assert "| full fine-tuning | – |" in md and "all weights" in md
    assert mem["st-lora"]["100"] == 100 * mem["st-lora"]["1"]  # one adapter per task
    assert mem["hyperlora"]["100"] == mem["hyperlora"]["1"] and mem["mt-lora"]["100"] == mem["mt-lora"]["1"]
    assert "hyperlora_ge_mt_lora_k1" in payload["targets"] and "Targets (issue 12)" in md
    # the adapted runs were trained on the source VLA's frozen EMA weights, from K = 1 demonstration per task
    cfg = json.loads((tmp / "work" / "runs" / "hyperlora_k1_s0" / "config.json").read_text())
    assert cfg["pretrained"] == str(tmp / "work" / "runs" / "source") and cfg["episodes_per_task"] == 1
    assert (tmp / "docs" / "hyperlora.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert json.loads((tmp / "docs" / "hyperlora.json").read_text()) == payload


def test_a_second_invocation_reuses_data_runs_and_evaluations(bench, rerun):
    tmp, argv, payload = bench
    runs = tmp / "work" / "runs"
    out, before, after = rerun(argv, runs)
    assert "demonstrations already collected" in out and f"{runs / 'source'}: already trained" in out
    for m in METHODS:
        assert f"{runs / f'{m}_k1_s0'}: already trained (2 steps), reusing it" in out
        assert f"{m}_k1_s0__adaptation.json: already evaluated, reusing it" in out
    assert after == before
    again = json.loads((tmp / "out.json").read_text())
    assert again["results"] == payload["results"]


def test_other_settings_and_bad_options_are_refused(bench, capsys):
    tmp, argv, _ = bench
    changed = [*argv]
    changed[changed.index("--steps") + 1] = "3"
    assert main(changed) == 2
    err = capsys.readouterr().err
    assert "settings.json: the work folder was made with other settings (steps: 2 there, 3 now)" in err
    assert "Traceback" not in err
    bad = [*argv]
    bad[bad.index("--shots") + 1] = "0,1"
    assert main(bad) == 2 and "--shots" in capsys.readouterr().err


def test_the_committed_split_is_disjoint_and_outside_mt10():
    from hyperpolicy.envs.manipulation.metaworld_env import MT10
    from hyperpolicy.envs.manipulation.splits import RELIABILITY_FILE

    split = load_split("hyperlora")
    assert split.source == MT10 and len(split.adaptation) >= 20 and len(split.unseen) >= 5
    assert not set(split.adaptation) & set(MT10) and not set(split.unseen) & set(MT10)
    rel = json.loads(RELIABILITY_FILE.read_text())["tasks"]
    assert all(rel[t]["success_rate"] >= 0.9 for t in (*split.adaptation, *split.unseen))
    assert set(rel) == {t for t in rel if t not in MT10} and len(rel) == 40


def test_targets_are_not_judged_when_the_source_learned_nothing():
    import copy
    import json
    from pathlib import Path

    from hyperpolicy.bench.hyperlora import markdown

    p = json.loads((Path(__file__).resolve().parents[2] / "docs/results/hyperlora.json").read_text())
    p["results"]["source"]["source"] = 0.0
    assert "Targets (issue 12): not judged" in markdown(p)
    learned = copy.deepcopy(p)
    learned["results"]["source"]["source"] = 0.5
    text = markdown(learned)
    assert "not judged" not in text and "HyperLoRA ≥ MT-LoRA at K = 1 on the adaptation tasks" in text
