"""One error path: what a user can cause is one line and exit 2; a bug keeps its traceback."""

from __future__ import annotations

import argparse

import pytest

from invehicle.cli import main, user_problem
from invehicle.cli._common import MAX_DURATION_S, duration, number, positive_float
from invehicle.errors import ConfigError


def _raised(fn):
    try:
        fn()
    except Exception as exc:  # noqa: BLE001 - the point is to look at it
        return exc
    raise AssertionError("did not raise")


def test_user_errors_become_one_line():
    assert user_problem(ConfigError("x: bad\nvalue")) == "x: bad value"
    os_error = _raised(lambda: open("/nonexistent/dir/file.txt"))
    assert user_problem(os_error) == "/nonexistent/dir/file.txt: No such file or directory"
    assert "out of range" in user_problem(_raised(lambda: float(10**400)))
    assert user_problem(_raised(lambda: int("abc"))).startswith("bad value: ")


def test_an_exception_raised_inside_a_library_names_the_library():
    import cantools

    exc = _raised(lambda: cantools.database.load_string("not a database"))
    assert not isinstance(exc, (ValueError, OSError))
    assert user_problem(exc).startswith("cantools failed: ")


def test_a_bug_in_invehicle_is_not_explained_away():
    def buggy():
        return {}["missing"]

    assert user_problem(_raised(buggy)) is None
    from invehicle.outputs import same_file

    assert user_problem(_raised(lambda: same_file(None, None))) is None  # type: ignore[arg-type]


def test_argparse_errors_are_one_line_too(capsys):
    with pytest.raises(SystemExit) as info:
        main(["replay", "x.log", "--speed", "nan"])
    assert info.value.code == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("invehicle replay: error: argument --speed")


@pytest.mark.parametrize("parse, text, words", [
    (positive_float, "nan", "finite"), (positive_float, "inf", "finite"),
    (positive_float, "0", "positive"), (positive_float, "x", "expected a number"),
    (duration, "1e300", f"at most {MAX_DURATION_S:g} s"), (duration, "-1", "positive"),
    (number(lo=1, integer=True), "1.5", "expected an integer"),
    (number(lo=1e-3, hi=1e3), "1e-300", "at least 0.001"),
])
def test_numeric_options_refuse_nan_inf_and_out_of_range(parse, text, words):
    with pytest.raises(argparse.ArgumentTypeError, match=words):
        parse(text)


def test_numeric_options_take_what_is_in_range():
    assert positive_float("2.5") == 2.5 and duration(str(MAX_DURATION_S)) == MAX_DURATION_S
    assert number(lo=0, hi=10, integer=True)("7") == 7


def test_a_library_error_type_raised_from_compiled_code_is_the_library_s():
    import cv2
    import numpy as np

    exc = _raised(lambda: cv2.imencode(".nosuchformat", np.zeros((2, 2, 3), np.uint8)))
    assert user_problem(exc).startswith("opencv-python-headless failed: ")
