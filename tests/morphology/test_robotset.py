"""Robot sets on disk: layout, manifest hashes, loading the UNIMAL release, the overlap check."""

from __future__ import annotations

import json

import pytest

from conftest import find_unimal_dir, requires_unimal
from hyperpolicy.morphology import from_mjcf, to_mjcf
from hyperpolicy.morphology.design import (
    DesignConfig,
    RobotSetError,
    check_disjoint,
    generate_robots,
    load_robot_set,
    morphology_hash,
    write_robot_set,
)
from hyperpolicy.utils.io import sha256_file

UNIMAL = find_unimal_dir()  # None without the real robots


@pytest.fixture(scope="module")
def robots():
    return generate_robots(4, seed=11)


def test_layout_and_manifest(tmp_path, robots):
    out = write_robot_set(tmp_path / "set", robots, config=DesignConfig().to_dict(), seed=11)
    names = sorted(r.name for r in robots)
    assert sorted(p.stem for p in (out / "xml").glob("*.xml")) == names
    assert sorted(p.stem for p in (out / "metadata").glob("*.json")) == names
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["seed"] == 11 and manifest["config"]["max_limbs"] == 10
    for e in manifest["robots"]:
        assert e["xml_sha256"] == sha256_file(out / "xml" / f"{e['name']}.xml")
        assert e["morphology_hash"] == morphology_hash(from_mjcf(out / "xml" / f"{e['name']}.xml"))
        meta = json.loads((out / "metadata" / f"{e['name']}.json").read_text())
        assert set(meta) == {"symmetric_limbs", "dof", "num_limbs"}
    loaded = load_robot_set(out)
    by_name = {r.name: r for r in robots}
    for m in loaded:
        assert m == by_name[m.name]
        assert m.metadata["symmetric_limbs"] == by_name[m.name].metadata["symmetric_limbs"]
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]  # no staging leftovers


def test_morphology_hash_ignores_formatting_and_names(robots):
    r = robots[0]
    reformatted = to_mjcf(r).replace("  ", "    ")
    assert morphology_hash(from_mjcf(reformatted)) == morphology_hash(r)
    assert morphology_hash(r.replace(name="other")) == morphology_hash(r)
    assert morphology_hash(robots[1]) != morphology_hash(r)


def test_refuses_existing_and_duplicate_names(tmp_path, robots):
    write_robot_set(tmp_path / "set", robots)
    with pytest.raises(RobotSetError, match="already exists"):
        write_robot_set(tmp_path / "set", robots)
    with pytest.raises(RobotSetError, match="duplicate"):
        write_robot_set(tmp_path / "dup", [robots[0], robots[0]])
    assert not (tmp_path / "dup").exists()


def test_failed_write_leaves_nothing(tmp_path, robots):
    bad = robots[0].replace(name="bad")
    bad = bad.replace(limbs=(bad.limbs[0].__class__(**{**bad.limbs[0].__dict__, "geoms": ()}),))
    with pytest.raises(RobotSetError, match="robot 'bad' cannot be written"):
        write_robot_set(tmp_path / "set", [robots[1], bad])
    assert list(tmp_path.iterdir()) == []


def test_manifest_detects_edited_file(tmp_path, robots):
    out = write_robot_set(tmp_path / "set", robots)
    f = next((out / "xml").glob("*.xml"))
    f.write_text(f.read_text().replace('density="', 'density="1'))
    with pytest.raises(RobotSetError, match="sha256"):
        load_robot_set(out)


@requires_unimal
def test_loads_unimal_release_without_manifest():
    robots = load_robot_set(UNIMAL)
    assert len(robots) == 100
    assert all("symmetric_limbs" in r.metadata and r.metadata["dof"] == r.dof for r in robots)


def test_check_disjoint_by_name_and_by_content(tmp_path, robots):
    train = write_robot_set(tmp_path / "train", robots[:3])
    ok = write_robot_set(tmp_path / "ok", robots[3:])
    assert check_disjoint(train, ok) == {"train": 3, "test": 1}
    # overlap by one robot's name
    by_name = write_robot_set(tmp_path / "by_name", [robots[3], robots[1]])
    with pytest.raises(RobotSetError, match=rf"same name \(1\): {robots[1].name}"):
        check_disjoint(train, by_name)
    # overlap by content: same body, new name, different formatting (no manifest)
    renamed = write_robot_set(tmp_path / "by_content", [robots[3], robots[2].replace(name="copy")])
    (renamed / "manifest.json").unlink()
    xml = renamed / "xml" / "copy.xml"
    xml.write_text(xml.read_text().replace("  ", "\t"))
    with pytest.raises(RobotSetError, match=rf"same morphology \(1\): copy \(test\) = {robots[2].name}"):
        check_disjoint(train, renamed)


def _with_parents(morph, parents):
    import dataclasses

    limbs = [dataclasses.replace(morph.limbs[i], parent=p) for i, p in enumerate(parents)]
    return morph.replace(limbs=limbs, contact_excludes=[])


def test_topology_key_is_the_canonical_tree_shape(robots):
    from hyperpolicy.morphology.design import topology_key

    m = robots[0]
    assert m.num_limbs >= 4
    # torso with children 1 and 2, limb 1 with child 3: "(" + sorted(["(())", "()"]) + ")"
    a = _with_parents(robots[0].replace(limbs=robots[0].limbs[:4]), [-1, 0, 0, 1])
    assert topology_key(a) == "((())())"
    b = _with_parents(robots[0].replace(limbs=robots[0].limbs[:4]), [-1, 0, 0, 2])  # isomorphic: child order
    assert topology_key(b) == topology_key(a)
    chain = _with_parents(robots[0].replace(limbs=robots[0].limbs[:4]), [-1, 0, 1, 2])
    assert topology_key(chain) == "(((())))"
    star = _with_parents(robots[0].replace(limbs=robots[0].limbs[:4]), [-1, 0, 0, 0])
    assert topology_key(star) == "(()()())"


def test_split_by_topology_holds_out_unseen_shapes_only():
    from hyperpolicy.morphology.design import split_by_topology, topology_key

    pool = generate_robots(10, seed=4)
    train, test = split_by_topology(pool, 3, 2, seed=0)
    assert len(train) == 3 and len(test) == 2
    assert not {topology_key(m) for m in train} & {topology_key(m) for m in test}
    assert not {m.name for m in train} & {m.name for m in test}
    again = split_by_topology(list(reversed(pool)), 3, 2, seed=0)  # the pool's order does not matter
    assert [m.name for m in again[0]] == [m.name for m in train]
    assert [m.name for m in again[1]] == [m.name for m in test]
    unseen = len([m for m in pool if topology_key(m) not in {topology_key(t) for t in train}])
    with pytest.raises(RobotSetError, match=f"{unseen + 1} held-out robots of unseen topology asked for"):
        split_by_topology(pool, 3, unseen + 1, seed=0)
    with pytest.raises(RobotSetError, match="11 training robots asked for, the pool holds 10"):
        split_by_topology(pool, 11, 0)
