"""The shared vocabulary sits on the ground floor: importing it, or an env, pulls in no upper floor."""

from __future__ import annotations

import json
import subprocess
import sys


def _modules_after(import_line: str) -> set[str]:
    listing = "print(json.dumps(sorted(m for m in sys.modules if m.startswith('hyperpolicy'))))"
    code = f"import sys, json\n{import_line}\n{listing}"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    return set(json.loads(out.stdout.strip().splitlines()[-1]))


def test_keys_module_imports_no_other_hyperpolicy_module():
    assert _modules_after("import hyperpolicy.keys") == {"hyperpolicy", "hyperpolicy.keys"}


def test_manipulation_env_does_not_import_the_data_floor():
    mods = _modules_after("import hyperpolicy.envs.manipulation")
    assert "hyperpolicy.keys" in mods
    assert not any(m == "hyperpolicy.data" or m.startswith("hyperpolicy.data.") for m in mods), sorted(mods)


def test_locomotion_env_imports_no_policy_or_trainer():
    mods = _modules_after("import hyperpolicy.envs.locomotion")
    upper = ("hyperpolicy.policies", "hyperpolicy.rl", "hyperpolicy.distill", "hyperpolicy.data", "hyperpolicy.cli")
    assert not [m for m in mods if m.startswith(upper)], sorted(mods)
