"""Controls for the fuzz table: the command lines it spoils work when nothing is spoiled.

Without these, a case could "pass" because its base command line was broken anyway (a
missing option, a world file the command cannot read): every base of cases.py that can run
here in a few seconds must exit 0, and ``--force`` must do what the refusals say it does.
"""

from __future__ import annotations

import json

import pytest

from .cases import BASE, BASE_MAKE, Case
from .runner import prepare, run_case

RUNNABLE = ["dump", "dump-log", "decode", "record", "replay", "eval", "saliency", "train",
            "export", "sim-generate", "sim-run", "run"]


def _run(name: str, argv: tuple[str, ...], world, case_dir, make=()) -> tuple[int, str]:
    case = Case(name, argv, tuple(make))
    argv_, env = prepare(case, world, case_dir)
    code, _out, err = run_case(case, argv_, env, case_dir)
    return code, err


@pytest.mark.slow
@pytest.mark.timeout(300)
@pytest.mark.parametrize("command", RUNNABLE)
def test_every_base_command_line_works_unspoilt(command: str, world, case_dir) -> None:
    code, err = _run(command, BASE[command], world, case_dir, BASE_MAKE.get(command, ()))
    assert code == 0, err[-3000:]


@pytest.mark.parametrize("spec", ["udacity:{udacity}", "drive:{drive}"])
def test_the_world_data_sets_evaluate(spec: str, world, case_dir) -> None:
    code, err = _run("eval", ("eval", "--checkpoint", "{ckpt}", "--data", spec, "--no-plot",
                              "--format", "json", "-o", "{tmp}/r.json"), world, case_dir)
    assert code == 0, err[-3000:]
    result = json.loads((case_dir / "r.json").read_text())
    assert result["models"][0]["frames"] > 0


def test_force_replaces_an_earlier_output_but_never_an_input(world, case_dir) -> None:
    earlier = case_dir / "out.jsonl"
    earlier.write_text("an earlier result\n")
    code, err = _run("decode", ("decode", "{tmp}/in.log", "-o", "{tmp}/out.jsonl", "--force"),
                     world, case_dir, (("in.log", "copy:log"),))
    assert code == 0, err
    assert earlier.read_text() != "an earlier result\n"
    assert not [p for p in case_dir.iterdir() if p.name.startswith(".tmp-")]
    code, err = _run("decode", ("decode", "{tmp}/in.log", "-o", "{tmp}/in.log", "--force"),
                     world, case_dir)
    assert code == 2 and "is also an input" in err
    assert (case_dir / "in.log").read_bytes() == world.log.read_bytes()
