"""``hyperpolicy bench hypervla`` end to end at a tiny budget: what it writes, how a rerun reuses every step, and
the refusal of a work folder made with other settings."""

from __future__ import annotations

import json

import pytest

from hyperpolicy.bench.common import add_train_seconds
from hyperpolicy.bench.hypervla import METHODS
from hyperpolicy.cli import main
from hyperpolicy.envs.manipulation.instructions import instruction
from vla.vla_data import TINY

SIZE = 16


@pytest.fixture(scope="module")
def bench(bench_tmp):
    tmp, text = bench_tmp, bench_tmp / "tiny_bert"
    overrides = {"all": {"text_encoder": str(text)}, **{m: {**TINY[m], "cnn_channels": [8, 16]} for m in METHODS}}
    argv = ["bench", "hypervla", "--tasks", "reach-v3", "--episodes-per-task", "2",
            "--image-size", str(SIZE), "--steps", "3", "--batch-size", "4", "--eval-episodes", "1",
            "--eval-max-steps", "15", "--workers", "1", "--policy-overrides", json.dumps(overrides),
            "--ablations", "hv_no_image",
            "--work", str(tmp / "work"), "--docs", str(tmp / "docs"), "--json", str(tmp / "out.json"),
            "--no-progress"]
    assert main(argv) == 0
    return tmp, argv, json.loads((tmp / "out.json").read_text())


def test_it_writes_json_markdown_and_plot_with_every_method(bench):
    tmp, _, payload = bench
    tasks = ["reach-v3"]  # one task: every Meta-World env takes ~4 s to make here
    assert payload["settings"]["tasks"] == tasks and payload["machine"]["cpu"]
    assert payload["command"].startswith("hyperpolicy bench hypervla --work")
    md = (tmp / "docs" / "hypervla.md").read_text()
    assert payload["command"] in md
    for m in METHODS:
        r = payload["methods"][m]
        (seed,) = r["seeds"].values()
        assert seed["steps"] == 3 and seed["config"]["steps"] == 3 and seed["config"]["policy"] == m
        assert seed["config"]["policy_config"]["image_size"] == SIZE and seed["train_seconds"] > 0
        # one evaluation episode per task: each success rate is 0 or 1, and the mean is their mean
        assert set(r["success"]) == set(tasks) and set(r["success"].values()) <= {0.0, 1.0}
        assert r["mean_success"] == pytest.approx(sum(r["success"].values()) / len(tasks))
        assert r["mean_success_precise"] == r["success"]["reach-v3"]  # reach is a precise-position task
        assert r["mean_success_large_object"] is None
        c = r["cost"]
        assert c["trainable_params"] > 0 and c["step_params"] > 0 and c["step_flops"] > 0
        assert c["hn_calls_per_episode"] == (1 if m == "hypervla" else 0)
        assert f"**{r['mean_success']:.2f}**" in md
        # one seed, one task, one episode: every interval is degenerate, [mean, mean], and holds the stored mean
        assert seed["successes"] == {"reach-v3": [int(r["success"]["reach-v3"])]} and "successes_derived" not in seed
        degenerate = [r["mean_success"]] * 2
        assert r["mean_success_ci"] == degenerate and r["success_ci"]["reach-v3"] == degenerate
        assert r["mean_success_precise_ci"] == [r["mean_success"]] * 2 and r["mean_success_large_object_ci"] is None
        assert f"**{r['mean_success']:.2f}** [{r['mean_success']:.2f}, {r['mean_success']:.2f}]" in md
    for m in ("hypervla", "monolithic"):  # the policies that read the instruction: evaluated with paraphrases too
        r = payload["methods"][m]
        para = r["seeds"]["0"]["paraphrase_success"]
        assert para.keys() == r["success"].keys() and set(para.values()) <= {0.0, 1.0}
        assert r["mean_success_paraphrase"] == pytest.approx(sum(para.values()) / len(para))
        assert r["seeds"]["0"]["paraphrase_successes"] == {t: [int(v)] for t, v in para.items()}
        assert r["mean_success_paraphrase_ci"] == [r["mean_success_paraphrase"]] * 2
        c = r["cost"]
        assert c["step_latency_us"] > 0 and c["step_latency_onnx_us"] > 0, c.get("onnx_note")
    assert payload["methods"]["base"]["mean_success_paraphrase"] is None
    assert payload["methods"]["base"]["mean_success_paraphrase_ci"] is None
    # the task-embedding CNN reads no instruction: no paraphrase evaluation; one embedding row per training task
    tc = payload["methods"]["task_cnn"]
    assert tc["mean_success_paraphrase"] is None and "paraphrase_success" not in tc["seeds"]["0"]
    assert tc["seeds"]["0"]["config"]["policy_config"]["tasks"] == [instruction("reach-v3")]
    assert "| task | HyperVLA | monolithic VLA (MSE) | base policy alone | task-embedding CNN |" in md
    assert payload["methods"]["hypervla"]["cost"]["generation_latency_us"] > 0
    abl = payload["methods"]["hv_no_image"]
    assert abl["policy"] == "hypervla" and abl["seeds"]["0"]["config"]["policy_config"]["hn_first_image"] is False
    assert "HyperVLA, HN without first image" in md
    t = payload["targets"]
    assert t["hypervla_mean_success"]["value"] == payload["methods"]["hypervla"]["mean_success"]
    assert t["hypervla_mean_success"]["target"] == 0.85  # the target, not re-derived here (see below)
    assert t["latency_ratio"]["ratio"] == pytest.approx(
        payload["methods"]["hypervla"]["cost"]["step_latency_us"] / payload["methods"]["monolithic"]["cost"][
            "step_latency_us"])
    assert "## The issue's targets" in md
    assert payload["intervals"]["level"] == 0.95 and payload["intervals"]["seed"] == 0
    assert "95 % confidence interval" in md and "With 1 episode per task an interval holds the spread" in md
    # degenerate intervals: every comparison is judged on the sign of its difference, every threshold on its value
    hv = payload["methods"]["hypervla"]
    for other in ("monolithic", "task_cnn", "base"):
        x = t[f"hypervla_vs_{other}_seen"]
        d = hv["mean_success"] - payload["methods"][other]["mean_success"]
        assert x["difference"] == pytest.approx(d) and x["difference_ci"] == [x["difference"]] * 2
        assert x["verdict"] == ("met" if d > 0 else "missed" if d < 0 else "tie") and x["met"] == (d > 0)
    assert t["hypervla_mean_success"]["ci"] == hv["mean_success_ci"]
    assert t["hypervla_mean_success"]["verdict"] == ("met" if hv["mean_success"] >= 0.85 else "missed")
    assert t["hypervla_precise_success"]["target"] == 0.6
    drop = t["hypervla_paraphrase_drop"]
    assert drop["drop"] == pytest.approx(hv["mean_success"] - hv["mean_success_paraphrase"])
    assert drop["verdict"] == ("met" if drop["drop"] <= 0.10 else "missed")
    assert set(payload["trivial"]) == {"zero", "random"}
    for v in payload["trivial"].values():
        assert v["mean_success"] in (0.0, 1.0)  # one task, one episode
    assert payload["trivial"]["zero"]["mean_success"] == 0.0  # an arm that does not move reaches no goal
    assert "zero action" in md
    assert all(len(payload["methods"][m]["seeds"]["0"]["loss_curve"]) >= 1 for m in METHODS)
    assert (tmp / "docs" / "hypervla_loss.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    hv, mono = payload["methods"]["hypervla"]["cost"], payload["methods"]["monolithic"]["cost"]
    # the specialist runs the vision encoder and the generated head only: fewer parameters than the HN holds
    assert hv["step_params"] < hv["trainable_params"] and hv["generated_params"] > 0
    assert mono["step_params"] == mono["trainable_params"]
    assert "params generated" in md
    assert (tmp / "docs" / "hypervla.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert json.loads((tmp / "docs" / "hypervla.json").read_text()) == payload


def test_the_state_observation_variant_reuses_the_demos_and_renders_nothing(bench, capsys):
    from hyperpolicy.vla.evaluate import VLAEvalConfig, env_config
    from hyperpolicy.vla.train import load_vla_run

    tmp, argv, _ = bench
    state = [a for a in argv]
    for flag, value in (("--work", str(tmp / "work_state")), ("--docs", str(tmp / "docs_state")),
                        ("--json", str(tmp / "state.json"))):
        state[state.index(flag) + 1] = value
    state[state.index("--ablations") + 1] = ""
    state += ["--obs", "state", "--demos", str(tmp / "work" / "demos"), "--methods", "hypervla,base",
              "--name", "hypervla_state", "--no-paraphrases"]
    assert main(state) == 0
    out = json.loads((tmp / "state.json").read_text())
    assert out["settings"]["obs"] == "state" and set(out["methods"]) == {"hypervla", "base"}
    for m in ("hypervla", "base"):
        cfg = out["methods"][m]["seeds"]["0"]["config"]
        assert cfg["policy_config"]["obs"] == "state" and cfg["data"] == str(tmp / "work" / "demos")
        r = out["methods"][m]
        assert set(r["success"].values()) <= {0.0, 1.0}
        assert r["mean_success"] == pytest.approx(sum(r["success"].values()) / len(r["success"]))
    assert not (tmp / "work_state" / "demos").exists()
    run = load_vla_run(tmp / "work_state" / "runs" / "hypervla_s0")
    assert env_config(run, VLAEvalConfig(tasks=("reach-v3",)), "reach-v3").render is False  # no camera needed
    assert (tmp / "docs_state" / "hypervla_state.md").exists() and not (tmp / "docs_state" / "hypervla.md").exists()


def test_a_second_invocation_reuses_data_runs_and_evaluations(bench, rerun):
    tmp, argv, payload = bench
    runs = tmp / "work" / "runs"
    out, before, after = rerun(argv, runs)
    assert "demonstrations already collected" in out
    for m in (*METHODS, "hv_no_image"):
        assert f"{runs / f'{m}_s0'}: already trained (3 steps), reusing it" in out
        assert f"{m}_s0.json: already evaluated, reusing it" in out
    assert after == before
    again = json.loads((tmp / "out.json").read_text())
    for m in METHODS:
        assert again["methods"][m]["success"] == payload["methods"][m]["success"]
        first, second = payload["methods"][m]["seeds"]["0"], again["methods"][m]["seeds"]["0"]
        assert second["train_seconds"] == first["train_seconds"]  # nothing trained this time


def test_finished_only_trains_nothing_and_leaves_out_the_unfinished_runs(bench, rerun):
    tmp, argv, payload = bench
    runs = tmp / "work" / "runs"
    more = list(argv)
    more[more.index("--json") + 1] = str(tmp / "finished.json")
    more[more.index("--ablations") + 1] = "hv_no_image,hv_text_noise"  # a variant that was never trained
    out, before, after = rerun(more + ["--finished-only"], runs)
    assert "hv_text_noise_s0: not finished, left out (--finished-only)" in out
    assert after == before and not (runs / "hv_text_noise_s0").exists()  # nothing trained or written into runs/
    again = json.loads((tmp / "finished.json").read_text())
    assert set(again["methods"]) == {*METHODS, "hv_no_image"}
    assert again["methods"]["hypervla"]["success"] == payload["methods"]["hypervla"]["success"]
    md = (tmp / "docs" / "hypervla.md").read_text()
    assert "Not finished yet: HyperVLA, text noise 0.5." in md


def test_a_work_folder_made_with_other_settings_is_refused_naming_the_file_and_fields(bench, capsys):
    tmp, argv, _ = bench
    changed = list(argv)
    changed[changed.index("--image-size") + 1] = "24"
    changed[changed.index("--steps") + 1] = "5"
    capsys.readouterr()
    assert main(changed) == 2
    err = capsys.readouterr().err
    assert "Traceback" not in err and str(tmp / "work" / "settings.json") in err
    assert "image_size: 16 there, 24 now" in err and "steps: 3 there, 5 now" in err


def test_bad_policy_overrides_are_refused(tmp_path, capsys):
    assert main(["bench", "hypervla", "--work", str(tmp_path / "w"), "--policy-overrides", '{"hypervla": 3}']) == 2
    assert main(["bench", "hypervla", "--work", str(tmp_path / "w"), "--policy-overrides", '{"octo": {}}']) == 2
    assert main(["bench", "hypervla", "--work", str(tmp_path / "w"), "--policy-overrides",
                 '{"all": {"no_such_field": 1}}']) == 2
    err = capsys.readouterr().err
    assert "--policy-overrides" in err and "'octo'" in err and "no_such_field" in err
    assert "Traceback" not in err and not (tmp_path / "w").exists()


def test_an_interrupted_run_is_resumed_to_its_budget(bench, tmp_path, capsys):
    from argparse import Namespace

    from hyperpolicy.bench.hypervla import parse_overrides, train_or_resume
    from hyperpolicy.runs import RunDir
    from hyperpolicy.vla.train import VLATrainConfig, train

    tmp, argv, _ = bench
    data = tmp / "work" / "demos"
    overrides = parse_overrides(argv[argv.index("--policy-overrides") + 1], ["base"])["base"]
    args = Namespace(steps=3, batch_size=4, no_progress=True)
    cfg = VLATrainConfig.preset_config("cpu", data=str(data), policy="base", policy_overrides=overrides, steps=3,
                                       batch_size=4, warmup_steps=1, checkpoint_every=1, progress=False)
    train(cfg, tmp_path / "base", max_steps=1, log=lambda s: None)  # stopped after 1 of 3 steps
    assert RunDir(tmp_path / "base").last_state()["step"] == 1
    capsys.readouterr()
    _, seconds = train_or_resume("base", data, overrides, 0, args, tmp_path / "base", None)
    assert "resuming at step 1" in capsys.readouterr().out and seconds > 0
    assert RunDir(tmp_path / "base").is_complete() and RunDir(tmp_path / "base").last_state()["step"] == 3


def test_training_times_of_two_invocations_on_one_work_folder_add_up(tmp_path):
    # two invocations with other --methods share WORK/train_seconds.json: each re-reads it before adding its run,
    # so neither drops the other's entries, and a resumed run's seconds add to its earlier ones
    path = tmp_path / "train_seconds.json"
    assert add_train_seconds(path, "hypervla_s0", 10.0) == {"hypervla_s0": 10.0}
    path.write_text(json.dumps({**json.loads(path.read_text()), "monolithic_s0": 7.0}))  # the other invocation
    assert add_train_seconds(path, "hypervla_s0", 2.5) == {"hypervla_s0": 12.5, "monolithic_s0": 7.0}
    assert json.loads(path.read_text()) == {"hypervla_s0": 12.5, "monolithic_s0": 7.0}


def test_the_success_target_is_met_at_the_threshold_and_missed_below_it():
    from hyperpolicy.bench.hypervla import TARGET_SUCCESS, targets

    def hv(x, ci=None):
        return {"hypervla": {"mean_success": x, "seeds_done": 1, **({"mean_success_ci": ci} if ci else {})}}

    assert TARGET_SUCCESS == 0.85
    # without an interval (a JSON from before them), the value alone: a zero-width interval
    assert targets(hv(0.85))["hypervla_mean_success"]["met"] is True
    assert targets(hv(0.8499))["hypervla_mean_success"]["met"] is False
    assert "hypervla_mean_success" not in targets({"hypervla": {"mean_success": 0.9, "seeds_done": 0}})
    # with one: met only when the lower bound reaches the target, missed when the upper bound falls short, else a tie
    for ci, verdict in (([0.85, 0.95], "met"), ([0.84, 0.95], "tie"), ([0.5, 0.8499], "missed")):
        x = targets(hv(0.9 if verdict != "missed" else 0.6, ci))["hypervla_mean_success"]
        assert (x["verdict"], x["met"], x["ci"]) == (verdict, verdict == "met", ci)


def crafted(outcomes, paraphrases=None, tasks=("reach-v3", "door-open-v3")) -> dict:
    """A variant's summarized result from per-episode outcomes ``(S, T, E)`` (and their paraphrased twins)."""
    import numpy as np

    from hyperpolicy.bench.hypervla import summarize

    seeds = {}
    for s, seed in enumerate(np.asarray(outcomes)):
        e = {"successes": {t: [int(x) for x in seed[i]] for i, t in enumerate(tasks)},
             "success": {t: float(np.mean(seed[i])) for i, t in enumerate(tasks)}, "mean_success": float(seed.mean())}
        if paraphrases is not None:
            para = np.asarray(paraphrases)[s]
            e["paraphrase_successes"] = {t: [int(x) for x in para[i]] for i, t in enumerate(tasks)}
            e["paraphrase_success"] = {t: float(np.mean(para[i])) for i, t in enumerate(tasks)}
            e["mean_success_paraphrase"] = float(para.mean())
        seeds[str(s)] = e
    res = {"policy": "hypervla", "seeds": seeds}
    summarize(res, tasks)
    return res


def test_hypervla_vs_another_method_is_met_missed_or_a_tie_by_the_interval_of_the_paired_difference():
    import numpy as np

    from hyperpolicy.bench.hypervla import targets

    rng = np.random.default_rng(0)
    ones, zeros = np.ones((3, 2, 10)), np.zeros((3, 2, 10))
    x = targets({"hypervla": crafted(ones), "monolithic": crafted(zeros)})["hypervla_vs_monolithic_seen"]
    assert (x["difference"], x["difference_ci"], x["verdict"], x["met"]) == (1.0, [1.0, 1.0], "met", True)
    x = targets({"hypervla": crafted(zeros), "monolithic": crafted(ones)})["hypervla_vs_monolithic_seen"]
    assert (x["difference_ci"], x["verdict"], x["met"]) == ([-1.0, -1.0], "missed", False)
    # two coins of 3 seeds x 2 tasks x 10 episodes: a gap well within their noise, the interval spans 0, a tie
    a, b = ((rng.random((2, 3, 2, 10)) < 0.5).astype(float))
    x = targets({"hypervla": crafted(a), "monolithic": crafted(b)})["hypervla_vs_monolithic_seen"]
    lo, hi = x["difference_ci"]
    assert lo < 0 < hi and x["verdict"] == "tie" and x["met"] is False
    assert lo <= x["difference"] <= hi
    # one seed each, identical outcomes layout by layout: a difference of exactly 0, a tie (the old rule: met)
    x = targets({"hypervla": crafted(a[:1]), "base": crafted(a[:1])})["hypervla_vs_base_seen"]
    assert (x["difference"], x["difference_ci"], x["verdict"]) == (0.0, [0.0, 0.0], "tie")
    # with 3 seeds the same outcomes still give a tie, but a wide one: the seeds are independent training runs
    x = targets({"hypervla": crafted(a), "base": crafted(a)})["hypervla_vs_base_seen"]
    assert x["difference"] == 0.0 and x["difference_ci"][0] < 0 < x["difference_ci"][1] and x["verdict"] == "tie"


def test_the_paraphrase_drop_pairs_the_same_runs_and_layouts():
    import numpy as np

    from hyperpolicy.bench.hypervla import targets

    a = (np.random.default_rng(1).random((2, 2, 10)) < 0.6).astype(float)
    same = targets({"hypervla": crafted(a, paraphrases=a)})["hypervla_paraphrase_drop"]
    assert (same["drop"], same["drop_ci"], same["verdict"]) == (0.0, [0.0, 0.0], "met")  # no drop at all
    lost = targets({"hypervla": crafted(np.ones((2, 2, 10)), paraphrases=np.zeros((2, 2, 10)))})
    assert lost["hypervla_paraphrase_drop"]["verdict"] == "missed"
    x = lost["hypervla_mean_success"]
    assert x["ci"] == [1.0, 1.0] and x["verdict"] == "met"


MACHINE = {"cpu": "test CPU", "logical_cores": 2, "usable_cores": 2, "gpus": [], "os": "Linux", "python": "3",
           "numpy": "2", "torch": "2", "mujoco": "3"}


def test_every_interval_holds_its_mean_and_the_markdown_shows_it():
    import numpy as np

    from hyperpolicy.bench.hypervla import markdown

    tasks = ("reach-v3", "door-open-v3")
    res = crafted((np.random.default_rng(2).random((3, 2, 10)) < 0.4).astype(float), tasks=tasks)
    for key in ("mean_success", "mean_success_precise", "mean_success_large_object"):
        lo, hi = res[f"{key}_ci"]
        assert 0 <= lo <= res[key] <= hi <= 1 and hi > lo  # 3 seeds x 10 episodes of a coin: a real width
    for t in tasks:
        lo, hi = res["success_ci"][t]
        assert lo <= res["success"][t] <= hi
    p = {"settings": {"obs": "state", "tasks": list(tasks), "episodes_per_task": 1, "steps": 1, "batch_size": 1,
                      "preset": "rank", "policy_preset": "cpu", "seeds": 3, "eval_seed": 1000,
                      "eval_episodes_per_task": 10},
         "command": "hyperpolicy bench hypervla", "date": "today", "machine": MACHINE, "methods": {"hypervla": res},
         "targets": {}}
    md = markdown(p, ["hypervla"], list(tasks))
    lo, hi = res["mean_success_ci"]
    assert f"**{res['mean_success']:.2f}** [{lo:.2f}, {hi:.2f}]" in md and "95 % confidence interval" in md
    assert "(`cpu` presets, bench preset `rank`)" in md


def test_the_rank_preset_has_the_protocol_of_a_benchmark_that_can_rank_on_the_cpu_models():
    from argparse import Namespace

    from hyperpolicy.bench.hypervla import BENCH_PRESETS, policy_preset, resolve_preset
    from hyperpolicy.envs.manipulation.metaworld_env import MT10

    args = Namespace(preset="rank", seeds=None, eval_episodes=None, steps=None, batch_size=None,
                     episodes_per_task=None)
    resolve_preset(args)
    assert args.seeds == 3 and args.eval_episodes >= 10 and args.eval_episodes * len(MT10) >= 100
    assert policy_preset("rank") == "cpu" and policy_preset("thesis") == "thesis"
    assert {k: v for k, v in BENCH_PRESETS["rank"].items() if k not in ("seeds", "eval_episodes")} == \
        {k: v for k, v in BENCH_PRESETS["cpu"].items() if k not in ("seeds", "eval_episodes")}  # the same runs
