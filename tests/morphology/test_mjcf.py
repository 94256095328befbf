"""MJCF parsing and writing on real robots: all 100 UNIMAL robots and Gymnasium's assets."""

from __future__ import annotations

import json
import math

import mujoco
import numpy as np
import pytest

from conftest import GYM_ROBOTS, gym_asset
from hyperpolicy.morphology import MorphologyError, diff, from_mjcf, to_mjcf


def test_all_unimal_robots_load_and_match_metadata(unimal_dir, unimal_files):
    for f in unimal_files:
        m = from_mjcf(f)
        meta = json.loads((unimal_dir / "metadata" / f"{f.stem}.json").read_text())
        assert m.name == f.stem
        assert m.num_limbs == meta["num_limbs"] + 1, f.name  # metadata does not count the torso
        assert m.dof == meta["dof"], f.name
        assert m.root_type == "free" and m.torso.name == "torso/0"
        names = {limb.name for limb in m.limbs}
        for a, b in meta["symmetric_limbs"]:
            assert f"limb/{a}" in names and f"limb/{b}" in names
        for limb in m.limbs[1:]:
            assert limb.geom.type == "capsule" and 1 <= len(limb.joints) <= 2
            assert all(j.actuated and j.gear in (150, 200, 250, 300) for j in limb.joints)


def test_unimal_round_trip_is_exact(unimal_files):
    for f in unimal_files:
        m = from_mjcf(f)
        again = from_mjcf(to_mjcf(m), name=m.name)
        assert not diff(m, again), (f.name, diff(m, again)[:3])
        assert m == again


def test_written_robot_simulates_like_the_original(unimal_files):
    """to_mjcf keeps every physical quantity: the same controls give the same trajectory."""
    for f in unimal_files[::10]:
        original = mujoco.MjModel.from_xml_path(str(f))
        ours = mujoco.MjModel.from_xml_string(to_mjcf(from_mjcf(f)))
        assert (original.nq, original.nv, original.nu) == (ours.nq, ours.nv, ours.nu)
        da, db = mujoco.MjData(original), mujoco.MjData(ours)
        rng = np.random.default_rng(0)
        for _ in range(100):
            da.ctrl[:] = db.ctrl[:] = rng.uniform(-1, 1, original.nu)
            mujoco.mj_step(original, da)
            mujoco.mj_step(ours, db)
        np.testing.assert_allclose(da.qpos, db.qpos, atol=1e-8)


@pytest.mark.parametrize("name", GYM_ROBOTS + ("walker2d",))
def test_gymnasium_assets_load_and_round_trip(name):
    path = gym_asset(name)
    model = mujoco.MjModel.from_xml_path(str(path))
    m = from_mjcf(path)
    assert m.num_actuators == model.nu
    expected_root = "free" if name in ("ant", "humanoid") else "planar"
    assert m.root_type == expected_root
    if expected_root == "planar":
        assert {rj.type for rj in m.root_joints} <= {"slide", "hinge"}
    assert abs(m.total_mass - model.body_mass[1:].sum()) < 1e-6
    again = from_mjcf(to_mjcf(m), name=m.name)
    assert not diff(m, again), diff(m, again)[:3]


def test_humanoid_keeps_three_hinges_in_one_limb_and_reports_dropped_tendons():
    m = from_mjcf(gym_asset("humanoid"))
    assert m.max_joints_per_limb == 3
    assert any("tendon" in d for d in m.metadata["dropped"])


def test_units_are_radians_and_gear_linked():
    xml = """<mujoco><compiler angle="degree"/><worldbody><body name="torso"><freejoint name="root"/>
      <geom type="sphere" size="0.1"/>
      <body name="leg" pos="0.1 0 0"><joint name="hip" type="hinge" axis="0 1 0" range="-30 60"/>
        <geom type="capsule" fromto="0 0 0 0 0 -0.3" size="0.05" density="500"/></body>
      </body></worldbody><actuator><motor joint="hip" gear="150" name="m_hip"/></actuator></mujoco>"""
    m = from_mjcf(xml)
    (i, j), = m.actuated_joints
    assert i == 1 and j.actuator == "m_hip" and j.gear == 150
    assert math.isclose(j.range[0], math.radians(-30)) and math.isclose(j.range[1], math.radians(60))
    leg = m.limbs[1]
    assert leg.geom.density == 500 and math.isclose(leg.geom.length, 0.3)
    assert math.isclose(leg.mass, 500 * math.pi * 0.05**2 * (4 / 3 * 0.05 + 0.3))


def test_tree_str_lists_every_limb(robot_files):
    m = from_mjcf(robot_files[0])
    text = m.tree_str()
    for limb in m.limbs:
        assert limb.name in text


# --- bad input ------------------------------------------------------------------------------------
_ROBOT = """<mujoco><worldbody>{bodies}</worldbody>{extra}</mujoco>"""
_LEG = ('<body name="torso"><freejoint/><geom type="sphere" size="0.1"/>'
        '<body name="leg"><joint name="hip" type="{jtype}"/><geom type="capsule" size="0.05" '
        'fromto="0 0 0 0 0 -0.3"/></body></body>')


def _err(xml_or_path) -> MorphologyError:
    with pytest.raises(MorphologyError) as info:
        from_mjcf(xml_or_path)
    return info.value


def test_malformed_xml_names_the_file(tmp_path):
    bad = tmp_path / "broken.xml"
    bad.write_text("<mujoco><worldbody><body name='a'></worldbody>")
    e = _err(bad)
    assert str(bad) in str(e) and "malformed" in str(e)


def test_missing_file_and_missing_root_body(tmp_path):
    assert "not found" in str(_err(tmp_path / "nope.xml"))
    e = _err("<mujoco><worldbody><geom type='plane' size='1 1 1'/></worldbody></mujoco>")
    assert "no root body" in str(e)


@pytest.mark.parametrize("jtype", ["ball", "slide"])
def test_unsupported_limb_joint_names_body_and_joint(jtype):
    e = _err(_ROBOT.format(bodies=_LEG.format(jtype=jtype), extra=""))
    assert e.body == "leg" and "hip" in str(e) and jtype in str(e)


def test_tendon_actuator_is_refused():
    extra = ('<tendon><fixed name="t"><joint joint="hip" coef="1"/></fixed></tendon>'
             '<actuator><motor tendon="t" name="tm"/></actuator>')
    e = _err(_ROBOT.format(bodies=_LEG.format(jtype="hinge"), extra=extra))
    assert "tendon" in str(e) and "'tm'" in str(e)


def test_two_robots_in_one_file_are_refused():
    two = _LEG.format(jtype="hinge") + _LEG.format(jtype="hinge").replace('"torso"', '"torso2"').replace(
        '"leg"', '"leg2"').replace('"hip"', '"hip2"')
    e = _err(_ROBOT.format(bodies=two, extra=""))
    assert "several robots" in str(e) and "torso2" in str(e)


def test_mesh_geom_and_servo_are_refused():
    mesh = ('<asset><mesh name="m" vertex="0 0 0 1 0 0 0 1 0 0 0 1"/></asset>')
    xml = ('<mujoco>' + mesh + '<worldbody><body name="torso"><freejoint/>'
           '<geom type="mesh" mesh="m"/></body></worldbody></mujoco>')
    e = _err(xml)
    assert "MESH" in str(e) and e.body == "torso"
    servo = '<actuator><position joint="hip" kp="10" name="p"/></actuator>'
    assert "servo" in str(_err(_ROBOT.format(bodies=_LEG.format(jtype="hinge"), extra=servo)))
