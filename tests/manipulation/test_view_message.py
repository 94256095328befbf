"""`demos view` says how many frames it wrote: a PNG strip shows --frames of them, a GIF all of them."""

from __future__ import annotations

from .conftest import SYN_LENGTHS
from .test_cli import run


def test_view_reports_the_frames_it_shows(synthetic_dataset, tmp_path, capsys):
    assert SYN_LENGTHS[2] > 4
    assert run(["demos", "view", str(synthetic_dataset), "--episode", "2", "--out", str(tmp_path / "s.png"),
                "--frames", "4"]) == 0
    assert f"(4 of the {SYN_LENGTHS[2]} frames of episode 2," in capsys.readouterr().out
    assert run(["demos", "view", str(synthetic_dataset), "--episode", "1", "--out", str(tmp_path / "e.gif")]) == 0
    assert f"(all {SYN_LENGTHS[1]} frames of episode 1," in capsys.readouterr().out
