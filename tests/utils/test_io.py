

def test_portable_path_names_no_machine(tmp_path, monkeypatch):
    from hyperpolicy.utils.io import portable_path

    (tmp_path / "repo").mkdir()
    monkeypatch.chdir(tmp_path / "repo")
    assert portable_path(tmp_path / "repo" / "runs" / "a") == "runs/a"
    assert portable_path(tmp_path / "shared" / "x.xml") == "../shared/x.xml"
    assert portable_path("runs/b") == "runs/b"


FULL = "Error while serializing: I/O error: No space left on device (os error 28)"
"""safetensors' message on a full disk (its SafetensorError is no OSError)."""


def test_a_failed_write_names_the_file_and_says_the_disk_is_full(tmp_path):
    """Issue 27: safetensors' real error type and an OSError ENOSPC, in an atomic file or folder, become one
    WriteError naming the destination (not its temporary name), and nothing is left behind."""
    import errno

    import pytest
    from safetensors import SafetensorError

    from hyperpolicy.utils.io import WriteError, atomic_dir, atomic_path, writing

    out = tmp_path / "model.safetensors"
    for error in (SafetensorError(FULL), OSError(errno.ENOSPC, "No space left on device")):
        full = rf"^{out}: cannot write it: the disk is full \(No space left on device\)"
        with pytest.raises(WriteError, match=full), atomic_path(out):
            raise error
        folder = tmp_path / "ckpt"
        with (pytest.raises(WriteError, match=r"ckpt/state.json: cannot write it: the disk is full"),
              atomic_dir(folder) as tmp, writing(folder / "state.json")):
            (tmp / "state.json").write_text("{}")
            raise error
        assert sorted(p.name for p in tmp_path.iterdir()) == []
    with pytest.raises(FileNotFoundError), atomic_path(out):  # other errors (a missing input) keep their message
        (tmp_path / "missing").read_text()
    assert not out.exists()


def test_the_command_line_reports_a_raw_safetensors_error_in_one_line(monkeypatch, capsys):
    """A SafetensorError that no writer named still ends in one error line (no traceback) saying the disk is full."""
    import argparse

    from safetensors import SafetensorError

    import hyperpolicy.cli as cli

    def full(args):
        raise SafetensorError(FULL)

    real = cli.build_parser

    def build():  # `robots info` raising the error
        parser = real()
        group = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction)).choices["robots"]
        info = next(a for a in group._actions if isinstance(a, argparse._SubParsersAction)).choices["info"]
        info.set_defaults(func=full)
        return parser

    monkeypatch.setattr(cli, "build_parser", build)
    assert cli.main(["robots", "info", "x"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("hyperpolicy robots: error: SafetensorError: ") and "(the disk is full)" in err, err
    assert "Traceback" not in err
