"""Every bad input the CLI must refuse, generated from tables (option x bad value, and so on).

Each :class:`Case` is a command line (``{tmp}``, ``{ckpt}``, ... are filled in by the runner)
with the bad files it needs (``make``: target -> maker name in world.py). Every case is a real
mistake a user could make: the command must exit 2 with one ``error:`` line, no traceback, and
leave every file as it was. A case whose argv would be *valid* does not belong here (the
generator tables list only values outside each option's documented range).
"""

from __future__ import annotations

from dataclasses import dataclass, field

from . import world as w

OWNED_ELSEWHERE = "control bounds: owned elsewhere"


@dataclass(frozen=True)
class Case:
    id: str
    argv: tuple[str, ...]
    make: tuple[tuple[str, str], ...] = ()  # (target relative to {tmp}, maker key)
    expect: str | None = None  # text the error line must contain (formatted like argv)
    process: bool = False  # in a subprocess: a hang or an overflow would take the suite down
    env: tuple[tuple[str, str], ...] = ()
    xfail: str | None = None
    inputs: tuple[str, ...] = field(default=())  # extra named inputs to hash (formatted)


VBUS = "virtual:fuzz"
CAMERA = "zmq:tcp://127.0.0.1:9"  # never reached: every case fails before the camera opens

# A valid command line per command; the generators change one thing in it.
BASE: dict[str, tuple[str, ...]] = {
    "dump": ("dump", "--bus", VBUS, "--duration", "0.2"),
    "dump-log": ("dump", "--log", "{log}"),
    "decode": ("decode", "{log}"),
    "record": ("record", "--bus", VBUS, "-o", "{tmp}/rec.log", "--duration", "0.2"),
    "replay": ("replay", "{log}", "--bus", VBUS, "-q"),
    "run": ("run", "--bus", VBUS, "--camera", CAMERA, "--checkpoint", "{ckpt}", "--engage", "off",
            "--duration", "0.5", "--out", "{tmp}/run"),
    "train": ("train", "--data", "udacity:{udacity}", "-o", "{tmp}/out", "--model", "pilotnet",
              "--epochs", "1", "--frame-batch", "8", "--val-fraction", "0.3"),
    "eval": ("eval", "--checkpoint", "{ckpt}", "--data", "udacity:{udacity}", "--no-plot"),
    "export": ("export", "--checkpoint", "{tmp}/m.pt"),
    "saliency": ("saliency", "--checkpoint", "{ckpt}", "--data", "udacity:{udacity}",
                 "--frames", "20", "-o", "{tmp}/sal"),
    "sim-generate": ("sim", "generate", "-o", "{tmp}/drive", "--minutes", "0.05", "--seed", "1",
                     "--size", "64x48", "-q"),
    "sim-run": ("sim", "run", "--bus", VBUS, "--seed", "1", "--duration", "0.5", "--report",
                "{tmp}/r.json"),
    "sim-controller": ("sim", "controller", "--bus", VBUS, "--truth", "zmq:tcp://127.0.0.1:9",
                       "--seed", "1", "--duration", "0.5", "--truth-wait", "0.5"),
    "demo": ("demo", "--seed", "1000", "--duration", "5", "--checkpoint", "{ckpt}", "--out",
             "{tmp}/demo"),
}
BASE_MAKE: dict[str, tuple[tuple[str, str], ...]] = {"export": (("m.pt", "copy:ckpt"),)}

# -- 1. numbers: option x values outside its documented range -----------------------------------
NOT_A_NUMBER = ("nan", "inf", "-inf", "1e309", "abc", "")  # 1e309: inf by another name
BAD_VALUES: dict[str, tuple[str, ...]] = {
    "duration": NOT_A_NUMBER + ("0", "-5", "86401", "1e300"),
    "positive": NOT_A_NUMBER + ("0", "-1", "-1e-9"),
    "nonneg": NOT_A_NUMBER + ("-1", "-1e-300"),
    "fraction": NOT_A_NUMBER + ("-0.1", "1", "1.5"),
    "crop": NOT_A_NUMBER + ("-0.1", "0.95", "1"),
    "lr": NOT_A_NUMBER + ("0", "-1e-4", "2"),
    "degrees": NOT_A_NUMBER + ("-1", "721"),
    "yaw": NOT_A_NUMBER + ("-1", "-1e-300", "20.5", "1e300"),
    "metres": NOT_A_NUMBER + ("-1", "-1e-300", "2.5", "1e300"),
    "speed": NOT_A_NUMBER + ("0", "-1", "1e-300", "0.0009", "1001", "1e300"),
    "gap": NOT_A_NUMBER + ("0", "-1", "86401"),
    "run_gap": NOT_A_NUMBER + ("0", "-1", "61"),
    "run_late": NOT_A_NUMBER + ("0", "-1", "10.5"),
    "camera_fps": ("0", "7", "25", "-5", "5.0", "abc", "", "nan"),
    "offset": NOT_A_NUMBER + ("11", "-11", "1e300"),
    "minutes": NOT_A_NUMBER + ("0", "1e-9", "0.01", "601", "-1"),
    "rate": NOT_A_NUMBER + ("0", "0.5", "201", "-50"),
    "posint": ("0", "-1", "1.5", "1e3", "abc", "", "nan", "inf"),
    "nonnegint": ("-1", "1.5", "abc", "", "nan"),
    "epochs": ("0", "-1", "100001", "1.5", "nan"),
    "threads": ("0", "-1", "257", "1.5", "nan", "abc"),
    "jobs": ("0", "-1", "65", "1.5", "nan"),
    "seed": ("-1", "4294967296", "1.5", "nan", "abc", "-3"),
    "size": ("0x0", "640", "x", "100000x100000", "nanxnan", "-640x480", "640x-480"),
    "simsize": ("0x0", "640", "x", "8x8", "5000x5000", "nanxnan", "-640x480"),
    "hexid": ("xyz", "-1", "20000000", "1.5", ""),
    "frames": ("1", "a:b", "1.5:3", "nan:nan"),
    "indices": ("-1", "a", "", "1.5", ","),
    "range": ("5:1", "-1:3", "a:b", "3", "2:2"),
    "mirror": ("phases:1,2", "phases:-1,1,1", "phases:0,0,0", "sometimes", "phases:a,b,c"),
}

OPTIONS: dict[str, tuple[tuple[str, str], ...]] = {
    "dump": (("--duration", "duration"), ("--count", "posint")),
    "dump-log": (("--id", "hexid"), ("--count", "posint")),
    "record": (("--duration", "duration"), ("--count", "posint")),
    "replay": (("--speed", "speed"), ("--max-gap", "gap")),
    "run": (("--duration", "duration"), ("--camera-offset", "offset"), ("--max-gap", "run_gap"),
            ("--max-late", "run_late"), ("--threads", "threads")),
    "train": (("--val-fraction", "fraction"), ("--val-chunks", "posint"),
              ("--crop-top", "crop"), ("--temporal-subsample", "posint"),
              ("--salient-deg", "degrees"), ("--salient-neighbours", "nonnegint"),
              ("--epochs", "epochs"), ("--lr", "lr"), ("--weight-decay", "nonneg"),
              ("--frame-batch", "posint"), ("--clip-grad", "positive"),
              ("--aux-weight", "nonneg"), ("--run-windows", "posint"),
              ("--fc-dropout", "fraction"), ("--seed", "seed"), ("--ema", "fraction"),
              ("--threads", "threads"), ("--input-size", "size"), ("--mirror", "mirror"),
              ("--yaw-shift", "yaw"), ("--yaw-gain", "yaw"), ("--lateral-gain", "yaw"),
              ("--lateral-shift", "metres")),
    "eval": (("--threads", "threads"), ("--frames", "frames")),
    "export": (("--tolerance", "positive"),),
    "saliency": (("--frames", "indices"), ("--mp4-range", "range")),
    "sim-generate": (("--minutes", "minutes"), ("--seed", "seed"), ("--jobs", "jobs"),
                     ("--size", "simsize")),
    "sim-run": (("--duration", "duration"), ("--seed", "seed"), ("--size", "simsize"),
                ("--camera-fps", "camera_fps")),
    "sim-controller": (("--duration", "duration"), ("--rate", "rate"), ("--seed", "seed"),
                       ("--truth-wait", "duration")),
    "demo": (("--duration", "duration"), ("--seed", "seed")),
}
# Where accepting the value would hang or overflow in a wait (issue 10's five hangs): these run
# in a subprocess with a timeout; the other values of the same options run in this process.
IN_A_CHILD = {("dump", "--duration", "inf"), ("record", "--duration", "inf"),
              ("run", "--duration", "inf"), ("sim-run", "--duration", "inf"),
              ("sim-controller", "--duration", "inf")}
SAMPLED_OPTIONS = {"--weight-decay", "--fc-dropout", "--run-windows", "--salient-neighbours",
                   "--temporal-subsample", "--val-chunks"}  # their kinds are covered elsewhere


def _with(base: tuple[str, ...], option: str, value: str) -> tuple[str, ...]:
    """``base`` with ``option`` set to ``value`` (``--opt=value``, so argparse never takes a
    negative number for an option)."""
    argv = list(base)
    if option in argv:
        i = argv.index(option)
        del argv[i:i + 2]
    return (*argv, f"{option}={value}") if option.startswith("--") else (*argv, option, value)


def numeric_cases() -> list[Case]:
    cases = []
    for command, options in OPTIONS.items():
        for option, kind in options:
            values = BAD_VALUES[kind]
            if option in SAMPLED_OPTIONS:
                values = values[::3]
            for value in values:
                process = (command, option, value) in IN_A_CHILD
                cases.append(Case(f"num-{command}-{option.lstrip('-')}={value or 'empty'}",
                                  _with(BASE[command], option, value),
                                  BASE_MAKE.get(command, ()), expect=option, process=process))
    return cases


# -- 2. outputs: existing files, folders, paths below a file, outputs that are inputs ---------
def output_cases() -> list[Case]:
    c: list[Case] = []

    def add(name: str, argv: tuple[str, ...], make: tuple[tuple[str, str], ...] = (),
            expect: str | None = None) -> None:
        c.append(Case(f"out-{name}", argv, make, expect))

    file_outputs = [  # (name, base command, option, suffix)
        ("decode-o", "decode", "-o", ".jsonl"), ("decode-stats", "decode", "--stats", ".json"),
        ("eval-o", "eval", "-o", ".md"), ("eval-plot", "eval", "--plot", ".png"),
        ("export-o", "export", "-o", ".onnx"), ("record-o", "record", "-o", ".log"),
        ("saliency-grid", "saliency", "--grid", ".png"),
        ("saliency-mp4", "saliency", "--mp4", ".mp4"),
        ("sim-run-report", "sim-run", "--report", ".json"),
        ("sim-run-bus-log", "sim-run", "--bus-log", ".log"),
    ]
    for name, command, option, suffix in file_outputs:
        base = BASE[command]
        if command == "eval" and option == "--plot":
            base = tuple(a for a in base if a != "--no-plot")
        if command == "saliency" and option == "--mp4":
            base = (*base, "--mp4-range", "15:25")
        made = BASE_MAKE.get(command, ())
        target = f"{{tmp}}/out{suffix}"
        add(f"{name}-exists", _with(base, option, target), made + ((f"out{suffix}", "file"),),
            "exists")
        add(f"{name}-is-a-folder", _with(base, option, target), made + ((f"out{suffix}", "dir"),),
            "folder")
        add(f"{name}-below-a-file", _with(base, option, f"{{tmp}}/afile/out{suffix}"),
            made + (("afile", "file"),), "is a file")
        add(f"{name}-exists-dotted-path", _with(base, option, f"{{tmp}}/x/../out{suffix}"),
            made + ((f"out{suffix}", "file"), ("x", "dir")), "exists")
    # outputs that are inputs (the files destroyed in issue 10), with and without --force
    same = [
        ("decode-log-is-output", ("decode", "{tmp}/in.log", "-o", "{tmp}/in.log"),
         (("in.log", "copy:log"),)),
        ("decode-stats-is-log", ("decode", "{tmp}/in.log", "--stats", "{tmp}/in.log"),
         (("in.log", "copy:log"),)),
        ("decode-output-is-stats", ("decode", "{log}", "-o", "{tmp}/a.json", "--stats",
                                    "{tmp}/a.json"), ()),
        ("decode-output-is-hardlink-of-log", ("decode", "{tmp}/in.log", "-o", "{tmp}/link.log"),
         (("link.log", "hardlink:log"),)),
        ("decode-output-is-profile", ("decode", "{log}", "--vehicle", "{tmp}/p.toml", "-o",
                                      "{tmp}/p.toml"), (("p.toml", "profile:copy"),)),
        ("eval-o-is-checkpoint", ("eval", "--checkpoint", "{tmp}/m.pt", "--data",
                                  "udacity:{udacity}", "--no-plot", "-o", "{tmp}/m.pt"),
         (("m.pt", "copy:ckpt"),)),
        ("eval-plot-is-checkpoint", ("eval", "--checkpoint", "{tmp}/m.pt", "--data",
                                     "udacity:{udacity}", "--plot", "{tmp}/m.pt"),
         (("m.pt", "copy:ckpt"),)),
        ("eval-o-is-labels", ("eval", "--checkpoint", "{ckpt}", "--data", "udacity:{tmp}/u",
                              "--no-plot", "-o", "{tmp}/u/labels.csv"), (("u", "copy:udacity"),)),
        ("eval-o-is-plot", ("eval", "--checkpoint", "{ckpt}", "--data", "udacity:{udacity}",
                            "-o", "{tmp}/a.png", "--plot", "{tmp}/a.png"), ()),
        ("export-o-is-checkpoint", ("export", "--checkpoint", "{tmp}/m.pt", "-o", "{tmp}/m.pt"),
         (("m.pt", "copy:ckpt"),)),
        ("export-o-is-hardlink-of-checkpoint", ("export", "--checkpoint", "{tmp}/m.pt", "-o",
                                                "{tmp}/link.pt"), (("link.pt", "hardlink:ckpt"),)),
        ("saliency-grid-is-checkpoint", ("saliency", "--checkpoint", "{tmp}/m.pt", "--data",
                                         "udacity:{udacity}", "--frames", "20", "--grid",
                                         "{tmp}/m.pt"), (("m.pt", "copy:ckpt"),)),
        ("saliency-grid-is-mp4", (*BASE["saliency"], "--grid", "{tmp}/a.mp4", "--mp4",
                                  "{tmp}/a.mp4", "--mp4-range", "15:25"), ()),
        ("sim-run-bus-log-is-report", (*BASE["sim-run"], "--bus-log", "{tmp}/r.json"), ()),
    ]
    for name, argv, make in same:
        add(name, argv, make)
        if any(a.startswith("-o") or a in ("--plot", "--grid", "--stats") for a in argv):
            add(f"{name}-force", (*argv, "--force"), make)
    # folders: run folders, drives, training runs, demo folders are never reused
    folder_cases = [
        ("run-out-nonempty", _with(BASE["run"], "--out", "{tmp}/r"), (("r", "nonempty_dir"),),
         "not empty"),
        ("run-out-is-a-file", _with(BASE["run"], "--out", "{tmp}/r"), (("r", "file"),),
         "not a folder"),
        ("run-out-below-a-file", _with(BASE["run"], "--out", "{tmp}/f/r"), (("f", "file"),),
         "is a file"),
        ("sim-generate-o-nonempty", _with(BASE["sim-generate"], "-o", "{tmp}/d"),
         (("d", "nonempty_dir"),), "not empty"),
        ("sim-generate-o-is-a-file", _with(BASE["sim-generate"], "-o", "{tmp}/d"),
         (("d", "file"),), "not a folder"),
        ("sim-generate-o-below-a-file", _with(BASE["sim-generate"], "-o", "{tmp}/f/d"),
         (("f", "file"),), "is a file"),
        ("demo-out-nonempty", _with(BASE["demo"], "--out", "{tmp}/d"), (("d", "nonempty_dir"),),
         "not empty"),
        ("demo-out-is-a-file", _with(BASE["demo"], "--out", "{tmp}/d"), (("d", "file"),),
         "not a folder"),
        ("train-o-is-a-file", _with(BASE["train"], "-o", "{tmp}/t"), (("t", "file"),),
         "not a folder"),
        ("train-o-below-a-file", _with(BASE["train"], "-o", "{tmp}/f/t"), (("f", "file"),),
         "is a file"),
        ("train-o-holds-best", _with(BASE["train"], "-o", "{tmp}/t"), (("t/best.pt", "copy:ckpt"),),
         "best.pt"),
        ("train-o-holds-last", _with(BASE["train"], "-o", "{tmp}/t"), (("t/last.pt", "copy:ckpt"),),
         "last.pt"),
        ("train-o-holds-log", _with(BASE["train"], "-o", "{tmp}/t"), (("t/log.csv", "file"),),
         "log.csv"),
        ("train-resume-and-force", (*_with(BASE["train"], "-o", "{tmp}/t"), "--resume",
                                    "--force"), (("t/last.pt", "copy:ckpt"),), "--resume"),
        ("saliency-out-is-a-file", _with(BASE["saliency"], "-o", "{tmp}/s"), (("s", "file"),),
         "not a folder"),
        ("saliency-overlay-exists", _with(BASE["saliency"], "-o", "{tmp}/s"),
         ((f"s/saliency_{w.T0 + 20 * 50_000_000}.png", "file"),), "exists"),
        ("export-default-onnx-exists", BASE["export"], (("m.pt", "copy:ckpt"),
                                                         ("m.onnx", "file")), "m.onnx"),
        ("eval-default-plot-exists", tuple(a for a in BASE["eval"] if a != "--no-plot"),
         (("runs/eval/tiny-udacity.png", "file"),), "tiny-udacity.png"),
        ("sim-run-default-bus-log-exists", BASE["sim-run"], (("r.can.log", "file"),),
         "r.can.log"),
        ("sim-run-default-report-exists", _with(BASE["sim-run"], "--report", "sim_report.json"),
         (("sim_report.json", "file"),), "sim_report.json"),
    ]
    for name, argv, make, expect in folder_cases:
        add(name, argv, make, expect)
    return c


# -- 3. garbage and truncated CAN logs ---------------------------------------------------------
def log_cases() -> list[Case]:
    c = []
    commands = {
        "dump": lambda p: ("dump", "--log", p),
        "decode": lambda p: ("decode", p, "-o", "{tmp}/out.jsonl"),
        "replay": lambda p: ("replay", p, "--bus", VBUS, "-q"),
        "demo": lambda p: ("demo", "--log-summary", "--log", p, "--vehicle", "dbw"),
    }
    for content in w.LOG_CONTENTS:
        for suffix in w.LOG_SUFFIXES:
            name = f"bad{suffix}"
            for command, argv in commands.items():
                c.append(Case(f"log-{command}-{content}{suffix}", argv(f"{{tmp}}/{name}"),
                              ((name, f"log:{content}:{suffix}"),), expect=name))
    for command, argv in commands.items():
        c.append(Case(f"log-{command}-missing", argv("{tmp}/absent.log"), (), "not found"))
        # (.txt is read: candump's console output is often saved as x.txt)
        c.append(Case(f"log-{command}-unknown-suffix", argv("{tmp}/x.dat"), (("x.dat", "file"),),
                      "unknown log format"))
    c += [
        Case("log-replay-far-future-timestamp", ("replay", "{tmp}/ff.log", "--bus", VBUS, "-q"),
             (("ff.log", "far_future_log"),), "jumps", process=True),
        Case("log-replay-far-future-timestamp-loop", ("replay", "{tmp}/ff.log", "--bus", VBUS,
                                                      "-q", "--loop"),
             (("ff.log", "far_future_log"),), "jumps"),
        Case("log-replay-nan-timestamp", ("replay", "{tmp}/t.csv", "--bus", VBUS, "-q"),
             (("t.csv", "nan_time_csv"),), "nan"),
        Case("sim-controller-no-publisher", ("sim", "controller", "--bus", VBUS, "--truth",
                                             "zmq:tcp://127.0.0.1:9", "--seed", "1",
                                             "--truth-wait", "1"), (), "no ground truth",
             process=True),
    ]
    return c


# -- 4. bus specs ---------------------------------------------------------------------------------
BAD_BUSES = {
    "unknown-interface": "nocan:0",
    "socketcan-bogus-option": "socketcan:vcan0,bogus_kw=1",
    "virtual-bogus-option": "virtual:x,bogus=1",
    "virtual-fd-not-an-option": "virtual:x,fd=maybe",
    "virtual-bool-maybe": "virtual:x,receive_own_messages=maybe",
    "virtual-int-float": "virtual:x,rx_queue_size=1.5",
    "option-without-value": "virtual:x,bitrate",
    "option-without-key": "virtual:x,=3",
    "rcvbuf-negative": "virtual:x,rcvbuf=-1",
    "rcvbuf-text": "virtual:x,rcvbuf=abc",
    "iface-on-virtual": "virtual:x,iface=127.0.0.1",
    "udp-hop-limit-text": "udp_multicast:239.74.1.1,hop_limit=abc",
    "udp-not-an-address": "udp_multicast:not-an-address",
    "udp-port-out-of-range": "udp_multicast:239.74.1.1,port=99999",
    "kvaser-without-driver": "kvaser:0",
    "socketcan-fd-maybe": "socketcan:vcan0,fd=maybe",
}


def bus_cases() -> list[Case]:
    c = []
    for command in ("dump", "record", "replay", "run", "sim-run", "sim-controller"):
        for name, spec in BAD_BUSES.items():
            c.append(Case(f"bus-{command}-{name}", _with(BASE[command], "--bus", spec)))
    c.append(Case("bus-demo-bogus-option", (*BASE["demo"], "--bus", "virtual:x,bogus=1"),
                  expect="bogus"))
    return c


# -- 5. checkpoints -------------------------------------------------------------------------------
def checkpoint_cases() -> list[Case]:
    commands = {
        "eval": ("eval", "--checkpoint", "{tmp}/bad.pt", "--data", "udacity:{udacity}",
                 "--no-plot"),
        "export": ("export", "--checkpoint", "{tmp}/bad.pt", "-o", "{tmp}/m.onnx"),
        "saliency": ("saliency", "--checkpoint", "{tmp}/bad.pt", "--data", "udacity:{udacity}",
                     "--frames", "20", "-o", "{tmp}/sal"),
        "run": _with(BASE["run"], "--checkpoint", "{tmp}/bad.pt"),
        "train-resume": (*BASE["train"], "--resume", "{tmp}/bad.pt"),
        "demo": _with(BASE["demo"], "--checkpoint", "{tmp}/bad.pt"),
    }
    c = []
    for command, argv in commands.items():
        for name in w.CHECKPOINTS:
            c.append(Case(f"ckpt-{command}-{name}", argv, (("bad.pt", f"ckpt:{name}"),),
                          expect="bad.pt"))
        c.append(Case(f"ckpt-{command}-missing", argv, (), expect="bad.pt"))
    return c


# -- 6. data sets (images, labels, drives) ------------------------------------------------------
def data_cases() -> list[Case]:
    commands = {
        "train": lambda spec: _with(BASE["train"], "--data", spec),
        "eval": lambda spec: _with(BASE["eval"], "--data", spec),
        "saliency": lambda spec: _with(_with(BASE["saliency"], "--data", spec), "--frames",
                                       "6"),
    }
    c = []
    for command, argv in commands.items():
        for name in w.UDACITY:
            c.append(Case(f"data-{command}-{name}", argv("udacity:{tmp}/d"),
                          (("d", f"udacity:{name}"),)))
        for name in w.DRIVES:
            c.append(Case(f"data-{command}-{name}", argv("drive:{tmp}/d"),
                          (("d", f"drive:{name}"),)))
        for name, spec, make in (
                ("missing-folder", "udacity:{tmp}/absent", ()),
                ("unknown-scheme-plain-folder", "{tmp}/d", (("d", "dir"),)),
                ("spec-is-a-file", "udacity:{tmp}/f", (("f", "file"),)),
                ("glob-matches-nothing", "drive:{tmp}/none*", ()),
        ):
            c.append(Case(f"data-{command}-{name}", argv(spec), make))
    return c


# -- 7. profiles, safety files, camera calibrations -------------------------------------------
PROFILES: dict[str, tuple[str, str] | bytes | str] = {
    "garbage": w.RANDOM,
    "invalid-toml": "name = \n[[[",
    "empty": "",
    "unknown-dbc": ('dbc = "dbw.dbc"', 'dbc = "no_such.dbc"'),
    "dbc-is-garbage": ('dbc = "dbw.dbc"', 'dbc = "{garbage_dbc}"'),
    "field-unknown-message": ('message = "SteerReport1"\nsignals = ["ANGLE"]',
                              'message = "NoSuchMessage"\nsignals = ["ANGLE"]'),
    "field-unknown-signal": ('signals = ["ANGLE"]', 'signals = ["NO_SUCH_SIGNAL"]'),
    "unknown-unit": ('unit = "deg"\ninvalid', 'unit = "parsecs"\ninvalid'),
    "period-nan": ("period_ms = 10", "period_ms = nan"),
    "period-inf": ("period_ms = 10", "period_ms = inf"),
    "period-negative": ("period_ms = 10", "period_ms = -1"),
    "period-1e-9": ("period_ms = 10", "period_ms = 1e-9"),
    "timeout-1e300": ("timeout_ms = 100", "timeout_ms = 1e300"),
    "timeout-zero": ("timeout_ms = 100", "timeout_ms = 0"),
    "driver-torque-1e300": ("driver_torque_nm = 2.0", "driver_torque_nm = 1e300"),
    "driver-torque-nan": ("driver_torque_nm = 2.0", "driver_torque_nm = nan"),
    "driver-torque-negative": ("driver_torque_nm = 2.0", "driver_torque_nm = -1.0"),
    "unknown-checksum": ('checksum = "j1850"', 'checksum = "md5"'),
    "unknown-counter-policy": ('counter_policy = "changed"', 'counter_policy = "bogus"'),
    "no-e2e-defaults": ('[e2e_defaults]\nchecksum = "j1850"\nchecksum_signal = "CRC"\n'
                        'counter_signal = "RC"\ncounter_policy = "changed"', ""),
    "fixed-field-out-of-range": ("CMD_TYPE = 2", "CMD_TYPE = 99"),
    "fixed-field-nan": ("CMD_TYPE = 2", "CMD_TYPE = nan"),
    "invalid-not-a-number": ("invalid = -819.2", 'invalid = "abc"'),
    "channels-not-a-list": ('channels = ["can0"]', "channels = 5"),
}
SAFETY: dict[str, tuple[str, str] | bytes | str] = {
    "garbage": w.RANDOM,
    "invalid-toml": "[limits\nmax_angle_deg = ",
    "empty": "",
    "max-angle-5000": ("max_angle_deg = 450.0", "max_angle_deg = 5000.0"),
    "max-angle-nan": ("max_angle_deg = 450.0", "max_angle_deg = nan"),
    "max-angle-inf": ("max_angle_deg = 450.0", "max_angle_deg = inf"),
    "max-angle-1e300": ("max_angle_deg = 450.0", "max_angle_deg = 1e300"),
    "max-angle-negative": ("max_angle_deg = 450.0", "max_angle_deg = -1.0"),
    "max-angle-text": ("max_angle_deg = 450.0", 'max_angle_deg = "wide"'),
    "rate-nan": ("max_rate_deg_s = 200.0", "max_rate_deg_s = nan"),
    "rate-zero": ("max_rate_deg_s = 200.0", "max_rate_deg_s = 0.0"),
    "lateral-inf": ("max_lateral_accel = 3.6", "max_lateral_accel = inf"),
    "steering-ratio-100": ("steering_ratio = 14.8", "steering_ratio = 100.0"),
    "steering-ratio-zero": ("steering_ratio = 14.8", "steering_ratio = 0.0"),
    "wheelbase-nan": ("wheelbase_m = 2.85", "wheelbase_m = nan"),
    "state-timeout-inf": ("state_ms = 100", "state_ms = inf"),
    "state-timeout-1e300": ("state_ms = 100", "state_ms = 1e300"),
    "camera-timeout-zero": ("camera_ms = 150", "camera_ms = 0"),
    "period-1e-9": ("period_ms = 20", "period_ms = 1e-9"),
    "period-1e9": ("period_ms = 20", "period_ms = 1e9"),
    "e2e-failures-1e9": ("e2e_failures = 5", "e2e_failures = 1000000000"),
    "e2e-failures-zero": ("e2e_failures = 5", "e2e_failures = 0"),
    "unknown-key": ("[limits]", "[limits]\nmax_angel_deg = 10.0"),
    "missing-limits": ("[limits]", "[limitz]"),
}
CAMERAS: dict[str, tuple[str, str]] = {
    "offset-nan": ("camera_to_can_offset_s = 0.0", "camera_to_can_offset_s = nan"),
    "offset-inf": ("camera_to_can_offset_s = 0.0", "camera_to_can_offset_s = inf"),
    "offset-3600": ("camera_to_can_offset_s = 0.0", "camera_to_can_offset_s = 3600.0"),
    "jpeg-quality-0": ("jpeg_quality = 90", "jpeg_quality = 0"),
    "jpeg-quality-101": ("jpeg_quality = 90", "jpeg_quality = 101"),
    "jpeg-quality-text": ("jpeg_quality = 90", 'jpeg_quality = "high"'),
    "jpeg-quality-nan": ("jpeg_quality = 90", "jpeg_quality = nan"),
    "width-zero": ("width = 640", "width = 0"),
    "fps-inf": ("fps = 20.0", "fps = inf"),
}


def config_cases() -> list[Case]:
    c = []
    profile_commands = {
        "decode": ("decode", "{log}", "--vehicle", "{tmp}/p.toml"),
        "dump": ("dump", "--log", "{log}", "--vehicle", "{tmp}/p.toml"),
        "run": _with(BASE["run"], "--vehicle", "{tmp}/p.toml"),
    }
    for command, argv in profile_commands.items():
        for name in PROFILES:
            if command != "run" and name.startswith("fixed"):
                continue  # decode/dump never send commands: the fixed fields are not theirs
            c.append(Case(f"profile-{command}-{name}", argv, (("p.toml", f"profile:{name}"),)))
        c.append(Case(f"profile-{command}-missing", _with(argv, "--vehicle", "lincoln"),
                      expect="lincoln"))
    for name in SAFETY:
        c.append(Case(f"safety-run-{name}", (*BASE["run"], "--safety", "{tmp}/s.toml"),
                      (("s.toml", f"safety:{name}"),)))
    c.append(Case("safety-run-missing", (*BASE["run"], "--safety", "{tmp}/absent.toml"),
                  expect="absent.toml"))
    for name in ("garbage", "period-1e9", "max-angle-nan"):  # checked before any process
        c.append(Case(f"safety-demo-{name}", (*BASE["demo"], "--safety", "{tmp}/s.toml"),
                      (("s.toml", f"safety:{name}"),)))
    c.append(Case("safety-demo-missing", (*BASE["demo"], "--safety", "{tmp}/absent.toml"),
                  expect="absent.toml"))
    for name in CAMERAS:
        env = (("INVEHICLE_HOME", "{tmp}/home"),)
        c.append(Case(f"camera-sim-generate-{name}", BASE["sim-generate"],
                      (("home", f"camera:{name}"),), env=env))
        c.append(Case(f"camera-sim-run-{name}", BASE["sim-run"], (("home", f"camera:{name}"),),
                      env=env))
        if name.startswith("offset"):
            c.append(Case(f"camera-run-{name}", BASE["run"], (("home", f"camera:{name}"),),
                          env=env))
    bad_cameras = {"unknown-scheme": "nocam:1", "zmq-udp": "zmq:udp://x", "empty": "",
                   "folder-missing": "folder:{tmp}/absent", "video-missing": "video:{tmp}/a.mp4",
                   "device-not-a-number": "device:abc"}
    for name, spec in bad_cameras.items():
        c.append(Case(f"camera-spec-run-{name}", _with(BASE["run"], "--camera", spec)))
    return c


def all_cases() -> list[Case]:
    cases = (numeric_cases() + output_cases() + log_cases() + bus_cases() + checkpoint_cases()
             + data_cases() + config_cases())
    ids = [c.id for c in cases]
    duplicates = {i for i in ids if ids.count(i) > 1}
    assert not duplicates, duplicates
    return cases
