"""The helpers the benchmark commands share: the evaluation cache (no simulator: a stand-in evaluation) and the
parsing of comma lists of choices."""

from __future__ import annotations

import json
import os
import re

import pytest

from hyperpolicy.bench.common import cached_evaluation
from hyperpolicy.runs import RunDir
from hyperpolicy.vla.evaluate import VLAEvalConfig


def test_an_evaluation_is_reused_while_config_step_fields_and_checkpoint_match(tmp_path, capsys):
    run_dir, cache = tmp_path / "run", tmp_path / "eval" / "run.json"
    rd = RunDir(run_dir)
    rd.checkpoint_path("step_2").mkdir(parents=True)
    rd.last_pointer.write_text("step_2\n")
    calls = []

    def evaluate(cfg=None, step=2, **fields):
        cfg = cfg or VLAEvalConfig(tasks=("reach-v3",))
        return cached_evaluation(cache, cfg, run_dir, step, lambda: calls.append(1) or {"n": len(calls)}, **fields)

    assert evaluate() == {"n": 1} and json.loads(cache.read_text())["result"] == {"n": 1}
    capsys.readouterr()
    assert evaluate() == {"n": 1} and "run.json: already evaluated, reusing it" in capsys.readouterr().out
    assert evaluate(VLAEvalConfig(tasks=("reach-v3",), workers=2, progress=False)) == {"n": 1}  # not in the key
    assert evaluate(VLAEvalConfig(tasks=("reach-v3",), episodes_per_task=2)) == {"n": 2}
    assert evaluate(VLAEvalConfig(tasks=("reach-v3",), episodes_per_task=2), step=3) == {"n": 3}
    assert evaluate(VLAEvalConfig(tasks=("reach-v3",), episodes_per_task=2), step=3, run="x") == {"n": 4}
    assert evaluate(VLAEvalConfig(tasks=("reach-v3",), episodes_per_task=2), step=3, run="x") == {"n": 4}
    st = rd.checkpoint_path("step_2").stat()
    os.utime(rd.checkpoint_path("step_2"), ns=(st.st_atime_ns, st.st_mtime_ns + 10**9))  # trained anew
    assert evaluate(VLAEvalConfig(tasks=("reach-v3",), episodes_per_task=2), step=3, run="x") == {"n": 5}
    cache.write_text("{not json")
    assert evaluate() == {"n": 6} and json.loads(cache.read_text())["result"] == {"n": 6}
    assert len(calls) == 6


def test_a_comma_list_of_choices_keeps_its_order_and_refuses_unknown_names():
    from hyperpolicy.bench.common import parse_choices

    assert parse_choices(" b, a,,", ("a", "b", "c"), "--methods") == ["b", "a"]
    assert parse_choices("", ("a", "b"), "--methods") == []
    with pytest.raises(ValueError, match=re.escape("--methods: unknown ['x']; choose from ['a', 'b']")):
        parse_choices("a,x", ("a", "b"), "--methods")
    with pytest.raises(ValueError, match=re.escape("--methods: unknown []; choose from ['a', 'b']")):
        parse_choices(" , ", ("a", "b"), "--methods", required=True)
