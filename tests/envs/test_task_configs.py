"""Task configs validate their geometry (no robot files needed)."""

from __future__ import annotations

import pytest

from hyperpolicy.envs.locomotion import make_config


@pytest.mark.parametrize("arena_x", [(-5.0, 1.0), (-1.0, 55.0), (3.0, 55.0), (-5.0, -3.0), (-5.0, 2.0)])
def test_obstacles_arena_must_contain_the_clear_zone(arena_x):
    with pytest.raises(ValueError, match="config field 'arena_x'"):
        make_config("obstacles", arena_x=arena_x)


def test_obstacles_arena_checks_against_the_clear_radius():
    assert make_config("obstacles", arena_x=(-5.0, 55.0)).arena_x == (-5.0, 55.0)
    assert make_config("obstacles", arena_x=(-1.0, 1.0), clear_radius=0.5).arena_x == (-1.0, 1.0)
    with pytest.raises(ValueError, match="arena_x"):
        make_config("obstacles", arena_x=(-1.0, 1.0), clear_radius=1.0)
    with pytest.raises(ValueError, match="clear_radius"):
        make_config("obstacles", clear_radius=-1.0)
