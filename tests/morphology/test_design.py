"""Design space: generator validity, symmetry, determinism, mutation operators, variants."""

from __future__ import annotations

import math

import mujoco
import numpy as np
import pytest

from conftest import UNIMAL_SKIP_REASON, unimal_xml_files
from hyperpolicy.morphology import compile_model, diff, from_mjcf, to_mjcf
from hyperpolicy.morphology.design import (
    OPERATORS,
    VARIANT_PARAMS,
    DesignConfig,
    com_lateral_offset,
    generate_robots,
    infer_symmetric_pairs,
    load_robot,
    make_variants,
    mirror_problems,
    mutate,
    problems,
    self_intersections,
    standing_check,
    symmetric_groups,
)
from hyperpolicy.morphology.design.geometry import segment_distance
from hyperpolicy.morphology.design.space import JOINT_RANGES_DEG, direction, joint_axes

REAL_FILES = unimal_xml_files()[:6]  # [] without the real robots: the tests using them skip


@pytest.fixture(scope="module")
def robots():
    return generate_robots(8, seed=123)


@pytest.fixture(scope="module")
def real_robots():
    if not REAL_FILES:
        pytest.skip(UNIMAL_SKIP_REASON)
    return [load_robot(f) for f in REAL_FILES]


# --- maths ---------------------------------------------------------------------------------------
def test_segment_distance_exact_cases():
    o, x = np.zeros(3), np.array([1.0, 0, 0])
    assert segment_distance(o, x, np.array([0.5, 1, 0]), np.array([0.5, 2, 0])) == pytest.approx(1.0)
    assert segment_distance(o, x, np.array([2.0, 0, 0]), np.array([3.0, 0, 0])) == pytest.approx(1.0)
    assert segment_distance(o, x, np.array([0, 0, 1.0]), np.array([1, 0, 1.0])) == pytest.approx(1.0)  # parallel
    assert segment_distance(o, x, np.array([0.5, -1, 0]), np.array([0.5, 1, 0])) == pytest.approx(0.0)  # crossing
    assert segment_distance(o, o, np.array([0, 3.0, 4.0]), np.array([0, 3.0, 4.0])) == pytest.approx(5.0)


def test_joint_axes_match_real_unimal_convention():
    # read off the real robots: a limb pointing along +x turns about z (limbx) and y (limby)
    ax = joint_axes(direction(0, 90))
    assert np.allclose(ax["x"], [0, 0, 1]) and np.allclose(ax["y"], [0, 1, 0])
    ax = joint_axes(direction(45, 90))
    assert np.allclose(ax["x"], [0.5, -0.5, math.sqrt(0.5)]) and np.allclose(ax["y"], [-0.5, 0.5, math.sqrt(0.5)])
    for theta in range(0, 360, 45):
        for phi in (90, 135, 180):
            d, ax = direction(theta, phi), joint_axes(direction(theta, phi))
            assert abs(d @ ax["x"]) < 1e-9 and abs(d @ ax["y"]) < 1e-9 and abs(ax["x"] @ ax["y"]) < 1e-9


def test_config_rejects_unknown_and_invalid():
    with pytest.raises(ValueError, match="unknown config key"):
        DesignConfig.from_dict({"max_limb": 3})
    with pytest.raises(ValueError, match="min_limbs"):
        DesignConfig(min_limbs=5, max_limbs=3)
    with pytest.raises(ValueError, match="mirroring"):
        DesignConfig(thetas_deg=(0, 45))
    assert DesignConfig.from_dict(DesignConfig(max_limbs=6).to_dict()) == DesignConfig(max_limbs=6)
    assert len(JOINT_RANGES_DEG) == 13


# --- generator -------------------------------------------------------------------------------------
def test_generated_robots_compile_and_follow_unimal_naming(robots):
    cfg = DesignConfig()
    for r in robots:
        model = compile_model(r)
        assert model.nbody == r.num_limbs + 1
        assert cfg.min_limbs <= r.num_limbs - 1 <= cfg.max_limbs
        assert r.num_actuators <= cfg.max_motors
        assert r.torso.name == "torso/0" and r.torso.geom.type == "sphere"
        for limb in r.limbs[1:]:
            ident = limb.name.split("/")[1]
            assert limb.name == f"limb/{ident}" and limb.geom.radius == pytest.approx(0.05)
            assert round(limb.geom.length - 0.05, 6) in (0.2, 0.3, 0.4)
            assert 1 <= len(limb.joints) <= 2
            for j in limb.joints:
                assert j.name in (f"limbx/{ident}", f"limby/{ident}") and j.actuator == j.name
                assert j.gear in cfg.gears
                assert tuple(round(math.degrees(x)) for x in j.range) in JOINT_RANGES_DEG
        assert len({limb.geom.density for limb in r.limbs[1:]}) == 1  # one limb density per robot
        assert r.metadata["dof"] == r.dof and r.metadata["num_limbs"] == r.num_limbs - 1
        ids = {int(limb.name.split("/")[1]) for limb in r.limbs[1:]}
        assert all(a in ids and b in ids for a, b in r.metadata["symmetric_limbs"])


def test_generated_robots_stand_at_reset(robots):
    for r in robots:
        ok, h0, h1 = standing_check(r)
        assert ok and h1 > 0.6 * h0, (r.name, h0, h1)


def test_generated_robots_stand_in_the_flat_env_under_zero_torque(robots):
    # A robot that falls under its own weight cannot learn to walk before it learns to stand; with the
    # old 0.5 s unperturbed check, 9 of 12 generated robots fell within 100 control steps here.
    from hyperpolicy.envs.locomotion.env import LocomotionEnv

    fallen = []
    for r in robots:
        env = LocomotionEnv(r, "flat", episode_length=300)
        env.reset(seed=0)
        for t in range(300):
            _, _, terminated, _, _ = env.step(np.zeros(env.action_space.shape, np.float32))
            if terminated:
                fallen.append((r.name, t))
                break
    assert len(fallen) <= 1, fallen


def test_standing_check_rejects_a_robot_balanced_on_an_unstable_equilibrium():
    # one thin vertical leg under the torso: it stands unperturbed, the perturbed trial tips it over
    from hyperpolicy.morphology.design.generator import torso_only
    from hyperpolicy.morphology.mjcf import with_inertia
    from hyperpolicy.morphology.tree import Geom, Joint, Limb

    base = torso_only("pole", 500.0, DesignConfig())
    leg = Limb(name="limb/1", parent=0, pos=(0.0, 0.0, -0.1), quat=(1.0, 0.0, 0.0, 0.0),
               geoms=(Geom(name="limb/1", type="capsule", size=(0.02, 0.3), pos=(0.0, 0.0, -0.3), density=500.0),),
               joints=(Joint(name="limbx/1", axis=(1.0, 0.0, 0.0), pos=(0.0, 0.0, 0.0),
                             range=(-1.0, 1.0), gear=150.0, actuator="limbx/1"),))
    pole = with_inertia(base.replace(limbs=(base.limbs[0], leg)))
    assert standing_check(pole, noise=0.0, trials=1)[0] is True
    assert standing_check(pole)[0] is False


def test_generated_robots_are_symmetric(robots):
    for r in robots:
        assert abs(com_lateral_offset(r)) < 1e-6
        assert mirror_problems(r) == []
        # pairs inferred from geometry alone agree with the recorded ones
        inferred = {tuple(sorted(int(r.limbs[i].name.split("/")[1]) for i in p)) for p in infer_symmetric_pairs(r)}
        assert inferred == {tuple(sorted(p)) for p in r.metadata["symmetric_limbs"]}
        # also with MuJoCo's own COM
        model = compile_model(r)
        data = mujoco.MjData(model)
        mujoco.mj_forward(model, data)
        assert abs(data.subtree_com[1, 1]) < 1e-6


def test_generated_robots_do_not_self_intersect(robots):
    for r in robots:
        assert self_intersections(r) == []
        assert problems(r, DesignConfig()) == []


def test_self_intersection_check_catches_overlap(robots):
    r = robots[0]
    i = next(i for i in range(1, r.num_limbs) if r.limbs[i].parent == 0)
    limb = r.limbs[i]
    # move a second copy of a torso limb onto it: same space, not exempt
    clone = limb.__class__(**{**limb.__dict__, "name": "limb/99", "joints": ()})
    bad = r.replace(limbs=(*r.limbs, clone))
    assert any("limb/99" in (a, b) for a, b, _ in self_intersections(bad))


def test_generation_is_deterministic():
    a = [to_mjcf(r) for r in generate_robots(3, seed=7)]
    b = [to_mjcf(r) for r in generate_robots(3, seed=7)]
    c = [to_mjcf(r) for r in generate_robots(3, seed=8)]
    assert a == b
    assert a != c
    assert to_mjcf(generate_robots(1, seed=7)[0]) == a[0]  # robot i does not depend on n


def test_generated_xml_round_trips(robots):
    for r in robots[:3]:
        assert diff(from_mjcf(to_mjcf(r)), r) == []


# --- mutations -----------------------------------------------------------------------------------
def _assert_valid(m, cfg):
    assert problems(m, cfg) == [], m.name
    assert mirror_problems(m, symmetric_groups(m), tol=0.011) == []
    compile_model(m)
    assert m.metadata["dof"] == m.dof and m.metadata["num_limbs"] == m.num_limbs - 1


@pytest.mark.parametrize("op", list(OPERATORS))
def test_operator_keeps_generated_and_real_robots_valid(op, robots, real_robots):
    cfg = DesignConfig()
    applied = 0
    for k, r in enumerate(robots[:4] + real_robots):
        out = OPERATORS[op](r, np.random.default_rng(k), cfg)
        if out is None:
            continue
        applied += 1
        assert diff(out, r), f"{op} returned an unchanged robot"
        _assert_valid(out, cfg)
        if op == "grow_limb":
            assert out.num_limbs > r.num_limbs
        if op == "delete_limb":
            assert out.num_limbs < r.num_limbs and r.num_limbs - 1 > 2
        if op in ("joint_angle", "gear", "density", "dof"):  # geometry untouched
            assert [limb.pos for limb in out.limbs] == [limb.pos for limb in r.limbs]
    assert applied >= 6, f"{op} applied to only {applied} robots"


def test_delete_limb_refuses_two_limb_robot():
    cfg = DesignConfig(min_limbs=2, max_limbs=2, require_standing=False)
    r = generate_robots(1, seed=0, config=cfg)[0]
    assert r.num_limbs - 1 == 2
    assert OPERATORS["delete_limb"](r, np.random.default_rng(0), cfg) is None


def test_grow_respects_token_limit(real_robots):
    cfg = DesignConfig()
    r = max(real_robots, key=lambda m: m.num_limbs)
    rng = np.random.default_rng(0)
    for _ in range(6):
        out = OPERATORS["grow_limb"](r, rng, cfg)
        if out is None:
            break
        r = out
        assert r.num_limbs <= cfg.max_tokens and r.num_actuators <= cfg.max_motors


def test_mutate_is_deterministic_and_valid(robots, real_robots):
    cfg = DesignConfig()
    for r in (robots[0], real_robots[0]):
        a, ops_a = mutate(r, 3, np.random.default_rng(5), cfg)
        b, ops_b = mutate(r, 3, np.random.default_rng(5), cfg)
        assert ops_a == ops_b and len(ops_a) == 3 and to_mjcf(a) == to_mjcf(b)
        _assert_valid(a, cfg)
    with pytest.raises(ValueError, match="k must be"):
        mutate(robots[0], 4, np.random.default_rng(0))


def test_real_pairs_inferred_without_metadata(real_robots):
    for r in real_robots:
        bare = r.replace(metadata={})
        assert symmetric_groups(bare) == symmetric_groups(r)


# --- variants ------------------------------------------------------------------------------------
def _joint_fields(m, field):
    return [getattr(j, field) for _, j in m.joints]


@pytest.mark.parametrize("param", VARIANT_PARAMS)
def test_variants_change_only_the_named_parameter(param, robots, real_robots):
    for r in (robots[1], real_robots[1]):
        vs = make_variants(r, param, 4, np.random.default_rng(0))
        assert len(vs) == 4 and len({v.name for v in vs}) == 4
        for v in vs:
            assert mirror_problems(v, symmetric_groups(v), tol=0.011) == []
            assert [limb.name for limb in v.limbs] == [limb.name for limb in r.limbs]
            fields = {"joint_range": "range", "gear": "gear", "damping": "damping", "armature": "armature"}
            for f in ("range", "gear", "damping", "armature", "axis", "stiffness"):
                same = np.allclose(_joint_fields(v, f), _joint_fields(r, f))
                assert same == (fields.get(param) != f), (param, f)
            dens_same = [limb.geom.density for limb in v.limbs] == [limb.geom.density for limb in r.limbs]
            assert dens_same == (param != "density")
            len_same = np.allclose([limb.geom.length for limb in v.limbs], [limb.geom.length for limb in r.limbs])
            assert len_same == (param != "limb_length")
            if param not in ("density", "limb_length"):
                assert [limb.inertial for limb in v.limbs] == [limb.inertial for limb in r.limbs]
                assert [limb.pos for limb in v.limbs] == [limb.pos for limb in r.limbs]
            if param == "limb_length":
                assert self_intersections(v) == []
            if param == "joint_range":
                assert all(tuple(round(math.degrees(x)) for x in j.range) in JOINT_RANGES_DEG for _, j in v.joints)
            compile_model(v)


def test_variants_reject_unknown_param(robots):
    with pytest.raises(ValueError, match="unknown variant parameter"):
        make_variants(robots[0], "friction", 4, np.random.default_rng(0))
