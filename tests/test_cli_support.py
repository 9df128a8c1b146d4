"""The helpers every command module shares: numbers from a flag, JSON output, user errors."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import typer

from demospace.cli_support import echo_json, parse_floats, parse_latent, user_errors
from demospace.errors import DemospaceError


@pytest.mark.parametrize(("text", "want"), [("0,0.5,-1", [0.0, 0.5, -1.0]), ("0, 0.5, -1", [0.0, 0.5, -1.0]),
                                            ("0 0.5 -1", [0.0, 0.5, -1.0]), ("1e-3,2,", [1e-3, 2.0])])
def test_parse_floats_reads_commas_and_spaces(text: str, want: list[float]) -> None:
    assert parse_floats(text, "--x") == want


def test_parse_floats_counts_and_names_the_flag() -> None:
    assert parse_floats("1,2,3", "--center", 3) == [1.0, 2.0, 3.0]
    with pytest.raises(DemospaceError) as err:
        parse_latent("0,1", 3)
    msg = str(err.value)
    assert "\n" not in msg and "--z needs 3 numbers" in msg and "3 latent dimensions" in msg
    assert "got 2" in msg and "3 comma-separated" in msg and "--z 0,0,0" in msg
    with pytest.raises(DemospaceError, match="--axis needs 3 numbers; got 4 in '1 2 3 4'"):
        parse_floats("1 2 3 4", "--axis", 3)
    with pytest.raises(DemospaceError, match="got 0"):
        parse_floats("", "--axis", 3)


def test_parse_floats_refuses_words_with_an_example() -> None:
    with pytest.raises(DemospaceError) as err:
        parse_floats("up", "--cone-axis", 3, example="0,0,-1")
    msg = str(err.value)
    assert msg.startswith("--cone-axis 'up'") and "e.g. --cone-axis 0,0,-1" in msg and "\n" not in msg


def test_echo_json_turns_arrays_into_lists(capsys: pytest.CaptureFixture[str]) -> None:
    echo_json({"z": np.array([1.5, 2.0]), "n": np.int64(3), "path": Path("a/b")})
    assert json.loads(capsys.readouterr().out) == {"z": [1.5, 2.0], "n": 3, "path": "a/b"}


def _exit_code(exc: BaseException, **kw: str) -> int:
    with pytest.raises(typer.Exit) as stop, user_errors(**kw):
        raise exc
    return stop.value.exit_code


def test_user_errors_prints_one_line_and_exits_2(capsys: pytest.CaptureFixture[str]) -> None:
    assert _exit_code(DemospaceError("bad thing; do this")) == 2
    assert capsys.readouterr().err == "error: bad thing; do this\n"
    assert _exit_code(FileNotFoundError(2, "No such file or directory", "no/such/dir.csv")) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: No such file or directory (no/such/dir.csv).") and "permissions" in err
    assert _exit_code(OSError(98, "Address already in use")) == 2
    assert capsys.readouterr().err == "error: Address already in use.\n"


def test_user_errors_on_ctrl_c(capsys: pytest.CaptureFixture[str]) -> None:
    assert _exit_code(KeyboardInterrupt(), interrupted="stopped; run it again") == 130
    assert "stopped; run it again" in capsys.readouterr().err
    with pytest.raises(KeyboardInterrupt), user_errors():
        raise KeyboardInterrupt
    with pytest.raises(ValueError), user_errors():  # not a user error: the traceback is wanted
        raise ValueError("a bug")
