"""The bench scaffold (``bench/common.py``): every bench's flags are its config's fields, a stamped command line
reruns the same config, every committed bench command still parses, the settings guard refuses a work folder made
with other settings before anything runs, and the report writer writes what it is given."""

from __future__ import annotations

import argparse
import dataclasses
import inspect
import json
import shlex
import sys
from pathlib import Path

import pytest

from hyperpolicy.bench.common import BenchConfig, bench_config, command_line, page_header, write_report
from hyperpolicy.cli import build_parser, main

REPO = Path(__file__).resolve().parents[2]


def _benches() -> dict[str, tuple[argparse.ArgumentParser, type]]:
    """bench name -> (its sub-parser, its config class: the one BenchConfig subclass of the module of its entry)."""
    top = build_parser()
    bench = next(a for a in top._actions if isinstance(a, argparse._SubParsersAction)).choices["bench"]
    subs = next(a for a in bench._actions if isinstance(a, argparse._SubParsersAction)).choices
    out = {}
    for name, p in subs.items():
        module = sys.modules[p.get_default("func").__module__]
        (cls,) = [c for _, c in inspect.getmembers(module, inspect.isclass)
                  if issubclass(c, BenchConfig) and c is not BenchConfig and c.__module__ == module.__name__]
        out[name] = (p, cls)
    return out


BENCHES = _benches()
REQUIRED = {"robots": "robots/xml", "json": "out.json", "experts": "experts", "split": "split"}
"""A value for each required flag of the benches (no bench reads them before its config is built)."""


def _default(f: dataclasses.Field):
    if f.default is not dataclasses.MISSING:
        return f.default
    return f.default_factory() if f.default_factory is not dataclasses.MISSING else dataclasses.MISSING


def test_every_bench_is_one_config_whose_fields_are_its_flags_in_order():
    assert set(BENCHES) == {"env", "data", "modumorph", "hyperdistill", "ppo", "hypervla", "hyperlora", "universal"}
    for name, (p, cls) in BENCHES.items():
        actions = [a for a in p._actions if a.option_strings and a.dest != "help"]
        fields = dataclasses.fields(cls)
        assert [a.dest for a in actions] == [f.name for f in fields], name
        for a, f in zip(actions, fields):
            assert a.option_strings == [f"--{f.name.replace('_', '-')}"], (name, f.name)
            assert a.help and a.help.strip(), f"bench {name} --{f.name}: no docstring under the field"
            default = _default(f)
            assert a.required == (default is dataclasses.MISSING), (name, f.name)
            if default is not dataclasses.MISSING:
                assert a.default == (list(default) if isinstance(default, tuple) else default), (name, f.name)


@pytest.mark.parametrize("name", sorted(BENCHES))
def test_the_stamped_command_line_reruns_the_same_config(name, tmp_path):
    p, cls = BENCHES[name]
    required = [a for a in p._actions if a.required]
    argv = ["bench", name, *[x for a in required for x in (a.option_strings[0], REQUIRED[a.dest])]]
    cfg = bench_config(build_parser().parse_args(argv), cls)
    line = command_line(name, cfg)
    assert line.startswith(f"hyperpolicy bench {name} --")
    again = bench_config(build_parser().parse_args(shlex.split(line)[1:]), cls)
    assert again == cfg


def _committed_commands() -> list[str]:
    out = {cmd for f in (REPO / "docs" / "results").rglob("*.json") for cmd in _walk(json.loads(f.read_text()))}
    return sorted(c for c in out if " (" not in c)  # a command with prose in it describes several runs


def _walk(x):
    if isinstance(x, dict):
        for k, v in x.items():
            if k == "command" and isinstance(v, str) and v.startswith("hyperpolicy bench "):
                yield v
            yield from _walk(v)
    elif isinstance(x, list):
        for v in x:
            yield from _walk(v)


def test_every_committed_bench_command_parses_into_its_config():
    commands = _committed_commands()
    assert len(commands) >= 15
    seen = set()
    for cmd in commands:
        argv = shlex.split(cmd)[1:]
        _, cls = BENCHES[argv[1]]
        cfg = bench_config(build_parser().parse_args(argv), cls)
        assert isinstance(cfg, cls)
        seen.add(argv[1])
    assert {"env", "modumorph", "hyperdistill", "ppo", "hypervla", "hyperlora", "universal"} <= seen


@pytest.mark.parametrize(("name", "field", "value"), [("modumorph", "steps", 2048), ("hyperdistill", "transitions", 7),
                                                      ("universal", "eval_episodes", 9)])
def test_the_settings_guard_refuses_a_work_folder_made_with_other_settings(name, field, value, tmp_path, capsys):
    p, cls = BENCHES[name]
    work = tmp_path / "work"
    argv = ["bench", name, "--work", str(work), *[x for a in p._actions if a.required
                                                  for x in (a.option_strings[0], str(tmp_path / REQUIRED[a.dest]))]]
    settings = bench_config(build_parser().parse_args(argv), cls).work_settings()
    assert field in settings
    work.mkdir()
    (work / "settings.json").write_text(json.dumps({**settings, field: value}))
    capsys.readouterr()
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert f"settings.json: the work folder was made with other settings ({field}: {value} there" in err
    assert "Traceback" not in err and sorted(work.iterdir()) == [work / "settings.json"]


def test_zero_shot_is_read_from_the_policy_classes():
    from hyperpolicy.bench.hyperlora import METHODS, method_policy, zero_shot
    from hyperpolicy.vla.policies import policy_class

    # ST-LoRA holds one adapter per training task: nothing for an unseen task; full fine-tuning is the monolithic
    # VLA, which reads any instruction
    assert {m: zero_shot(m) for m in METHODS} == {"hyperlora": True, "mt-lora": True, "st-lora": False,
                                                  "full-ft": True}
    assert all(zero_shot(m) is policy_class(method_policy(m)).zero_shot for m in METHODS)


def test_method_labels_are_read_from_the_policy_classes():
    """The benches print a policy's ``label``; a bench keeps only its own variants' (an ablation: the policy's
    label + what it changes). The labels are those the committed pages print."""
    from hyperpolicy.bench import hyperdistill, hyperlora, hypervla, modumorph, universal
    from hyperpolicy.distill.students import LABELS, STUDENTS
    from hyperpolicy.policies import policy_class as loco_policy
    from hyperpolicy.vla.policies import policy_class as vla_policy

    for bench in (hyperdistill, hyperlora, hypervla, modumorph, universal):
        assert not hasattr(bench, "LABELS") and not hasattr(bench, "FAMILY"), bench.__name__
    assert {m: hypervla.label(m) for m in hypervla.METHODS} == {m: vla_policy(m).label for m in hypervla.METHODS}
    assert [hypervla.label(m) for m in hypervla.METHODS] == ["HyperVLA", "monolithic VLA (MSE)", "base policy alone",
                                                             "task-embedding CNN"]
    assert {v: hypervla.label(v) for v in hypervla.ABLATIONS} == {
        "hv_no_norm": "HyperVLA, no context norm.", "hv_diffusion": "HyperVLA, diffusion head",
        "hv_no_image": "HyperVLA, HN without first image", "hv_frozen_vision": "HyperVLA, frozen vision",
        "hv_text_noise": "HyperVLA, text noise 0.5"}
    assert [hyperlora.label(m) for m in (*hyperlora.METHODS, "source")] == [
        "HyperLoRA", "MT-LoRA", "ST-LoRA", "full fine-tuning", "source VLA (no adaptation)"]
    assert {m: modumorph.label(m) for m in modumorph.METHODS} == {
        "metamorph_star": "MetaMorph*", "modumorph": "ModuMorph (FA+HN)", "modumorph_fa": "FA only",
        "modumorph_hn": "HN only"}
    # the students' labels: one table, built from their policies' labels (bench hyperdistill and universal read it)
    assert set(LABELS) == set(STUDENTS) and LABELS["hyperdistill"] == loco_policy("hyperdistill").label
    assert LABELS == {"hyperdistill": "HyperDistill", "modumorph": "ModuMorph (oracle)", "tf_compressed":
                      "TF (compressed)", "modumorph_compressed": "ModuMorph (compressed)",
                      "multi_robot_mlp": "multi-robot MLP"}
    assert hyperdistill._label("hn_rl") == "HN-RL (PPO)" and hyperdistill._label("modumorph") == "ModuMorph (oracle)"
    assert universal.label("multi_robot_mlp") == "DAgger -> multi-robot MLP"


def test_a_count_below_its_minimum_is_refused_naming_the_flag():
    from hyperpolicy.bench.modumorph import ModuMorphBenchConfig

    with pytest.raises(ValueError, match="--ablation-seeds must be >= 1, got 0"):
        ModuMorphBenchConfig(json="x", ablation_seeds=0)
    assert ModuMorphBenchConfig(json="x").ablation_seeds is None  # None: the flag left unset


MACHINE = {"cpu": "test CPU", "logical_cores": 2, "usable_cores": 2, "gpus": [], "os": "Linux", "python": "3",
           "numpy": "2", "torch": "2", "mujoco": "3"}


def test_the_report_writer_writes_json_plots_and_the_page_and_keeps_notes(tmp_path):
    from hyperpolicy.utils.machine import machine_markdown

    payload = {"command": "hyperpolicy bench x --seeds 2", "date": "2026-12-30T10:00:00+00:00", "machine": MACHINE,
               "commit": "0123456789abcdef" * 2 + "01234567", "value": 3}
    page = tmp_path / "docs" / "x.md"
    page.parent.mkdir()
    page.write_text("# stale\n\n## Notes\n\n- by hand\n")
    drawn = []
    written = write_report(payload, json=[tmp_path / "a.json", None, tmp_path / "docs" / "x.json"],
                           plots={tmp_path / "docs" / "x.png": lambda p, path: drawn.append((p["value"], path))},
                           page=(page, lambda p: "\n".join([*page_header("X", p), f"value {p['value']}", ""])),
                           keep_notes=True)
    assert written == [tmp_path / "a.json", tmp_path / "docs" / "x.json", tmp_path / "docs" / "x.png", page]
    assert json.loads((tmp_path / "a.json").read_text()) == payload
    assert json.loads((tmp_path / "docs" / "x.json").read_text()) == payload
    assert drawn == [(3, tmp_path / "docs" / "x.png")]
    text = page.read_text()
    assert text.startswith("# X\n\nProduced by `hyperpolicy bench x --seeds 2` on 2026-12-30T10:00:00+00:00 "
                           "(commit 0123456789ab).\n\n")
    assert f"Machine: {machine_markdown(MACHINE)}." in text and "value 3" in text and "stale" not in text
    assert text.endswith("## Notes\n\n- by hand\n")
    assert "(commit" not in "\n".join(page_header("X", {**payload, "commit": None}))
