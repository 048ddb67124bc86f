"""hil-design refuses bad arguments and input files in one line, with exit status 2."""

from __future__ import annotations

import pytest

from apps.design_cli import main


def _run(argv: list[str], capsys: pytest.CaptureFixture[str]) -> tuple[int, str]:
    try:
        code = main(argv)
    except SystemExit as exc:  # argparse
        code = int(exc.code or 0)
    err = capsys.readouterr().err
    return code, err


@pytest.mark.parametrize(
    ("argv", "words"),
    [
        (["--gamma-factor", "nan"], "--gamma-factor"),
        (["--gamma-factor", "0.9"], "--gamma-factor"),
        (["--gamma-factor", "abc"], "not a number"),
        (["--grid", "1"], "--grid"),
        (["--random", "-3"], "--random"),
        (["--lyapunov", "diagonal"], "--lyapunov"),
        (["--solver", "SCS"], "--solver"),
        (["--params", "/nonexistent/saucer.toml"], "no such file"),
    ],
)
def test_bad_arguments_fail_in_one_line(argv, words, capsys, tmp_path) -> None:
    code, err = _run([*argv, "--out", str(tmp_path / "g.json"), "--catalogue", "off"], capsys)
    assert code == 2
    assert words in err
    assert len(err.strip().splitlines()) == 1
    assert "Traceback" not in err
    assert not (tmp_path / "g.json").exists()


@pytest.mark.parametrize("content", ["[vehicle\nmass = ", "[vehicle]\nmass = -3.0\n", "\xff\xfe"])
def test_bad_parameter_files_fail_in_one_line(content, capsys, tmp_path) -> None:
    bad = tmp_path / "bad.toml"
    bad.write_bytes(content.encode("latin-1"))
    code, err = _run(["--params", str(bad), "--out", str(tmp_path / "g.json"),
                      "--catalogue", "off"], capsys)
    assert code == 2
    assert str(bad) in err
    assert len(err.strip().splitlines()) == 1


def test_output_that_is_a_directory_fails_in_one_line(capsys, tmp_path) -> None:
    code, err = _run(["--out", str(tmp_path), "--catalogue", "off"], capsys)
    assert code == 2 and "is a directory" in err and len(err.strip().splitlines()) == 1
