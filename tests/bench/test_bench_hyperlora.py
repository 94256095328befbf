"""``hyperpolicy bench hyperlora`` end to end at a tiny scale (one source, one adaptation and one unseen task, tiny
models made here): what it writes, how a rerun reuses every step, and refusals of bad settings."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from hyperpolicy.bench.hyperlora import METHODS, label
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
        assert f"| {label(m)} | 1 |" in md
        # per-episode outcomes kept; one seed, one task, one episode: every interval is degenerate, [mean, mean]
        assert run["adaptation_episodes"] == {"button-press-v3": [int(run["adaptation"])]}
        k1 = res[m]["k1"]
        assert k1["adaptation_ci"] == [k1["adaptation"]] * 2
        assert (k1["unseen_ci"] is None) == (m == "st-lora") and (k1["source_ci"] is None) == (m == "st-lora")
        assert f"| {label(m)} | 1 | {k1['adaptation']:.2f} [{k1['adaptation']:.2f}, {k1['adaptation']:.2f}]" in md
    for g in ("adaptation", "unseen", "source"):
        assert res["source"][f"{g}_ci"] == [res["source"][g]] * 2 and len(res["source"][f"{g}_episodes"]) == 1
    assert payload["intervals"]["level"] == 0.95 and "95 % confidence interval" in md
    # degenerate intervals: HyperLoRA >= MT-LoRA is judged on the sign of the difference; the boolean is "met"
    j = payload["targets"]["judged"]["hyperlora_ge_mt_lora_k1"]
    d = res["hyperlora"]["k1"]["adaptation"] - res["mt-lora"]["k1"]["adaptation"]
    assert j["difference"] == d and j["difference_ci"] == [d, d]
    assert j["verdict"] == ("met" if d > 0 else "missed" if d < 0 else "tie")
    assert payload["targets"]["hyperlora_ge_mt_lora_k1"] == (j["verdict"] == "met")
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


def crafted(outcomes: dict[str, list]) -> dict:
    """Results of methods at K = 1 from their adaptation outcomes, method -> (S, T, E) nested lists."""
    import numpy as np

    from hyperpolicy.bench.hyperlora import episode_sample

    out = {}
    for m, sample in outcomes.items():
        runs = {f"{m}_k1_s{s}": {"adaptation": float(np.mean(seed)),
                                 "adaptation_episodes": {f"task{i}": list(ep) for i, ep in enumerate(seed)}}
                for s, seed in enumerate(sample)}
        mean = float(np.mean([r["adaptation"] for r in runs.values()]))
        out[m] = {"runs": runs, "k1": {"adaptation": mean}, "cost": {"adapter_bytes": {"1": 1}}}
        assert episode_sample(list(runs.values()), "adaptation").shape == np.shape(sample)
    return out


def test_hyperlora_vs_mt_lora_is_met_missed_or_a_tie_by_the_interval_of_the_difference():
    import numpy as np

    from hyperpolicy.bench.hyperlora import targets

    ones, zeros = np.ones((2, 3, 10)).tolist(), np.zeros((2, 3, 10)).tolist()
    t = targets(crafted({"hyperlora": ones, "mt-lora": zeros}), ["hyperlora", "mt-lora"], [1])
    assert t["hyperlora_ge_mt_lora_k1"] is True and t["judged"]["hyperlora_ge_mt_lora_k1"]["verdict"] == "met"
    assert t["judged"]["hyperlora_ge_mt_lora_k1"]["difference_ci"] == [1.0, 1.0]
    t = targets(crafted({"hyperlora": zeros, "mt-lora": ones}), ["hyperlora", "mt-lora"], [1])
    assert t["hyperlora_ge_mt_lora_k1"] is False and t["judged"]["hyperlora_ge_mt_lora_k1"]["verdict"] == "missed"
    a, b = (np.random.default_rng(0).random((2, 2, 3, 10)) < 0.5).astype(float).tolist()  # two coins
    t = targets(crafted({"hyperlora": a, "mt-lora": b}), ["hyperlora", "mt-lora"], [1])
    j = t["judged"]["hyperlora_ge_mt_lora_k1"]
    assert j["difference_ci"][0] < 0 < j["difference_ci"][1] and j["verdict"] == "tie"
    assert t["hyperlora_ge_mt_lora_k1"] is False  # a tie is not met


def test_within_10_percent_of_st_lora_is_judged_on_hyperlora_minus_0_9_st_lora():
    import numpy as np

    from hyperpolicy.bench.hyperlora import markdown, targets

    def rate(r):  # 1 seed, 1 task, 10 episodes with r successes: no spread over seeds; over episodes, paired
        return [[[1.0] * r + [0.0] * (10 - r)]]

    # equal rates of 0.6 on the same layouts: every paired replicate is 0.1 x its rate >= 0, so met (unpaired
    # episodes would span 0)
    t = targets(crafted({"hyperlora": rate(6), "st-lora": rate(6)}), ["hyperlora", "st-lora"], [1])
    j = t["judged"]["hyperlora_within_10pct_of_st_lora_k1"]
    assert j["scale"] == 0.9 and j["difference"] == pytest.approx(0.06) and j["verdict"] == "met"
    assert 0 <= j["difference_ci"][0] < j["difference_ci"][1] and t["hyperlora_within_10pct_of_st_lora_every_k"]
    # 0.0 vs 1.0: missed; 0.5 vs 0.6 over 10 episodes: the interval spans 0, a tie
    t = targets(crafted({"hyperlora": rate(0), "st-lora": rate(10)}), ["hyperlora", "st-lora"], [1])
    assert t["judged"]["hyperlora_within_10pct_of_st_lora_every_k"]["verdict"] == "missed"
    t = targets(crafted({"hyperlora": rate(5), "st-lora": rate(6)}), ["hyperlora", "st-lora"], [1])
    j = t["judged"]["hyperlora_within_10pct_of_st_lora_k1"]
    assert j["difference_ci"][0] < 0 < j["difference_ci"][1] and j["verdict"] == "tie"
    assert t["hyperlora_within_10pct_of_st_lora_every_k"] is False
    assert np.isclose(j["difference"], 0.5 - 0.9 * 0.6)
    p = json.loads((Path(__file__).resolve().parents[2] / "docs/results/hyperlora.json").read_text())
    p["results"]["source"]["source"] = 0.5
    p["targets"] = {**p["targets"], "judged": {**t["judged"]}}
    assert "within 10 % of ST-LoRA at every K, HyperLoRA - 0.9 ST-LoRA: tie" in markdown(p)


def _variant(tmp: Path, argv: list[str], name: str, *extra: str) -> list[str]:
    """``argv`` on a copy of the fixture's work folder (its runs and evaluations), writing NAME's page to docs_NAME."""
    import shutil

    shutil.copytree(tmp / "work", tmp / f"work_{name}")
    out = [*argv, *extra]
    for flag, value in (("--work", tmp / f"work_{name}"), ("--docs", tmp / f"docs_{name}"),
                        ("--json", tmp / f"out_{name}.json")):
        out[out.index(flag) + 1] = str(value)
    return out


def test_only_runs_the_named_jobs_and_writes_no_page(bench, capsys):
    tmp, argv, _ = bench
    only = _variant(tmp, argv, "only", "--seeds", "2", "--only", "hyperlora_k1_s1")
    work = tmp / "work_only"
    source_evals = sorted((work / "eval").glob("source__*.json"))
    before = {f: f.stat().st_mtime_ns for f in source_evals}
    assert main(only) == 0
    out = capsys.readouterr().out
    assert (work / "runs" / "hyperlora_k1_s1").is_dir()
    assert (work / "eval" / "hyperlora_k1_s1__adaptation.json").is_file()
    assert not (work / "runs" / "mt-lora_k1_s1").exists() and "--only: the jobs are done" in out
    assert {f: f.stat().st_mtime_ns for f in source_evals} == before  # the source's evaluation is not a job named
    assert main([*only[:-1], "source"]) == 0  # 'source': the source's evaluation (another folder: evaluated anew)
    assert len(source_evals) == 3 and all(f.stat().st_mtime_ns != before[f] for f in source_evals)
    assert not (tmp / "docs_only").exists() and not (tmp / "out_only.json").exists()
    for bad, named in (("hyperlora_k2_s0", "K of --shots 1"), ("hyperlora_k1_s2", "seed < --seeds 2"),
                       ("lora_k1_s0", "a method of --methods"), ("nonsense", "'nonsense'")):
        assert main([*only[:only.index("--only")], "--only", bad]) == 2
        err = capsys.readouterr().err
        assert f"--only: '{bad}' is not a job of this invocation" in err and named in err and "Traceback" not in err


def test_finished_only_trains_nothing_and_counts_each_rows_seeds(bench, capsys):
    tmp, argv, payload = bench
    fin = _variant(tmp, argv, "fin", "--seeds", "2", "--finished-only")
    assert main(fin) == 0
    out = capsys.readouterr().out
    work = tmp / "work_fin"
    assert not any((work / "runs").glob("*_s1"))  # nothing trained: only seed 0 is finished
    assert "hyperlora_k1_s1: not finished, left out (--finished-only)" in out
    p = json.loads((tmp / "out_fin.json").read_text())
    for m in METHODS:  # the finished seed 0 alone, as the fixture's one-seed benchmark
        assert list(p["results"][m]["runs"]) == [f"{m}_k1_s0"] and p["results"][m]["k1"]["seeds"] == 1
        assert p["results"][m]["k1"]["adaptation"] == payload["results"][m]["k1"]["adaptation"]
    md = (tmp / "docs_fin" / "hyperlora.md").read_text()
    k1 = p["results"]["hyperlora"]["k1"]
    assert f"| HyperLoRA | 1 | {k1['adaptation']:.2f} [" in md and md.count(" | 1 |\n") == len(METHODS)
    # a K with no finished run: left out of the table, its targets not judged
    p["results"]["st-lora"]["k1"] = None
    from hyperpolicy.bench.hyperlora import markdown, targets

    t = targets(p["results"], METHODS, [1])
    assert "hyperlora_within_10pct_of_st_lora_k1" not in t["judged"]
    assert t["judged"]["hyperlora_within_10pct_of_st_lora_every_k"]["verdict"] is None
    p["targets"] = t
    p["results"]["source"]["source"] = 0.5  # a source that learned: the targets are judged on the page
    text = markdown(p)
    assert "| ST-LoRA | 1 | 0" not in text and "| MT-LoRA | 1 | 0" in text
    assert "HyperLoRA - 0.9 ST-LoRA: not measured" in text
    # no finished run at all: refused, naming the folder
    import shutil

    shutil.rmtree(work / "runs")
    (work / "runs").mkdir()
    shutil.copytree(tmp / "work" / "runs" / "source", work / "runs" / "source")
    assert main(fin) == 2
    err = capsys.readouterr().err
    assert "--finished-only: no adaptation run is finished" in err and "Traceback" not in err


def test_side_eval_episodes_sets_the_unseen_and_forgetting_groups_episodes(bench, capsys):
    tmp, argv, payload = bench
    side = _variant(tmp, argv, "side", "--side-eval-episodes", "2")
    assert main(side) == 0
    p = json.loads((tmp / "out_side.json").read_text())
    assert p["settings"]["side_eval_episodes_per_task"] == 2 and p["settings"]["eval_episodes_per_task"] == 1
    run = p["results"]["hyperlora"]["runs"]["hyperlora_k1_s0"]
    assert [len(v) for v in run["adaptation_episodes"].values()] == [1]  # the adaptation tasks keep --eval-episodes
    assert [len(v) for v in run["unseen_episodes"].values()] == [2] and \
        [len(v) for v in run["source_episodes"].values()] == [2]
    assert [len(v) for v in p["results"]["source"]["unseen_episodes"].values()] == [2]
    assert "(2 episode(s) per task for these two groups)" in (tmp / "docs_side" / "hyperlora.md").read_text()
    assert "episode(s) per task for these two groups" not in (tmp / "docs" / "hyperlora.md").read_text()
    assert main([*side, "--side-eval-episodes", "0"]) == 2
    assert "--side-eval-episodes must be >= 1, got 0" in capsys.readouterr().err
