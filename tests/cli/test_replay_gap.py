"""``replay --max-gap``: a log whose time jumps further is refused at that frame, not waited
for (one frame stamped years ahead would make the replay sleep for years)."""

from __future__ import annotations

from invehicle.cli import main


def _log(tmp_path, gap_s: float):
    path = tmp_path / "gap.log"
    path.write_text(f"(100.000000) can0 100#00\n({100 + gap_s:.6f}) can0 100#01\n"
                    f"({100.01 + gap_s:.6f}) can0 100#02\n")
    return path


def test_a_jump_beyond_max_gap_is_refused_before_the_wait(tmp_path, capsys):
    assert main(["replay", str(_log(tmp_path, 2e9)), "--bus", "virtual:gap", "-q"]) == 2
    err = capsys.readouterr().err
    assert "jumps by +2e+09 s at frame 2" in err and "stopped after 1 frame" in err


def test_a_long_silence_plays_with_a_larger_max_gap(tmp_path, capsys):
    log = _log(tmp_path, 100.0)
    assert main(["replay", str(log), "--bus", "virtual:gap", "-q", "--max-gap", "200",
                 "--speed", "1000"]) == 0
    assert "replayed 3 frames" in capsys.readouterr().err
