"""Hundreds of bad inputs through every subcommand: each one line, exit 2, no file changed.

The cases come from the tables in cases.py (option x bad value, output x kind of clash, log
content x suffix x command, bus spec x command, damaged checkpoint x command, damaged data set
x command, broken profile / safety file / calibration). For each: the exit status is 2,
stderr is exactly one ``invehicle CMD: error: ...`` line (no traceback, no summary of nothing,
no warnings before it; a child process may add python-can's import-time notices), every file
in the case's folder, in the shared world of good inputs and on the command line is byte for
byte what it was (and nothing was added: no half-written output, no temporary file left).
"""

from __future__ import annotations

import re

import pytest

from .cases import Case, all_cases
from .runner import prepare, run_case, snapshot

CASES = all_cases()
ERROR_LINE = re.compile(r"^invehicle [a-z]+(?: [a-z]+)?: error: \S")


def _param(case: Case):
    marks = [pytest.mark.xfail(strict=False, reason=case.xfail)] if case.xfail else []
    return pytest.param(case, id=case.id, marks=marks)


def test_the_suite_has_at_least_500_cases() -> None:
    assert len(CASES) >= 500, len(CASES)
    commands = {" ".join(c.argv[:2]) if c.argv[0] == "sim" else c.argv[0] for c in CASES}
    assert commands >= {"dump", "decode", "replay", "record", "run", "train", "eval", "export",
                        "saliency", "sim generate", "sim run", "sim controller", "demo"}


@pytest.mark.timeout(120)  # in this process too: a hang fails its case, not the suite
@pytest.mark.parametrize("case", [_param(c) for c in CASES])
def test_bad_input_is_one_error_line_exit_2_and_changes_no_file(case: Case, world, case_dir
                                                                ) -> None:
    tmp_path = case_dir
    argv, env = prepare(case, world, tmp_path)
    before = snapshot(tmp_path, world, argv)
    code, _out, err = run_case(case, argv, env, tmp_path)
    after = snapshot(tmp_path, world, argv)
    assert code == 2, f"exit {code!r} for invehicle {' '.join(argv)}\n{err[-3000:]}"
    assert "Traceback" not in err, err[-3000:]
    errors = [line for line in err.splitlines() if "error:" in line]
    assert len(errors) == 1, err[-3000:]
    if not case.process:  # (a child's stderr also holds python-can's import-time log lines)
        assert err.strip() == errors[0], f"more than the error line:\n{err[-3000:]}"
    assert ERROR_LINE.match(errors[0]), errors[0]
    if case.expect:
        want = case.expect.format(tmp=tmp_path, **world.mapping())
        assert want in errors[0], (want, errors[0])
    changed = {k for k in before["files"].keys() | after["files"].keys()
               if before["files"].get(k) != after["files"].get(k)}
    assert not changed, f"files changed: {sorted(changed)[:10]}"
    moved = {k for k in before["stamps"].keys() | after["stamps"].keys()
             if before["stamps"].get(k) != after["stamps"].get(k)}
    assert not moved, f"shared or checkout files changed: {sorted(moved)[:10]}"
