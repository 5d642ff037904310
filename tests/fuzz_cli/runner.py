"""Run one command line as a user would (in this process, or in a child) and snapshot files.

In-process is the default: ``invehicle.cli.main(argv)`` with stdout/stderr captured, the
working directory set to the case's folder and warnings as a user sees them (pytest turns them
into errors, the CLI does not). A child process is used where the process boundary matters:
a case that would hang or overflow if it were accepted gets a timeout instead.
"""

from __future__ import annotations

import contextlib
import hashlib
import io
import os
import signal
import subprocess
import sys
import traceback
import warnings
from pathlib import Path

from invehicle.paths import project_root

from . import world as w
from .cases import CAMERAS, PROFILES, SAFETY, Case

TIMEOUT_S = 60.0
_SIGNALS = (signal.SIGINT, signal.SIGTERM, signal.SIGUSR1, signal.SIGUSR2)


def maker(key: str) -> w.Maker:
    if key in w.BASIC:
        return w.BASIC[key]
    kind, _, name = key.partition(":")
    if kind == "ckpt":
        return w.CHECKPOINTS[name]
    if kind == "udacity":
        return w.UDACITY[name]
    if kind == "drive":
        return w.DRIVES[name]
    if kind == "log":
        content, suffix = name.split(":")
        return w.log_file(content, suffix)
    if kind == "camera":
        return w.home_camera(*CAMERAS[name])
    if kind in ("profile", "safety"):
        table = PROFILES if kind == "profile" else SAFETY
        source = w.DBW if kind == "profile" else w.SAFETY
        spec = table.get(name, ("", ""))  # "copy": the file as shipped
        if not isinstance(spec, tuple):
            return w._write(spec)
        old, new = spec

        def make(tmp: Path, world: w.World, target: Path) -> None:
            garbage = tmp / "garbage.dbc"
            garbage.write_bytes(w.RANDOM)
            text = source.read_text()
            assert old in text, (name, old)
            target.write_text(text.replace(old, new.replace("{garbage_dbc}", str(garbage)), 1))
        return make
    raise KeyError(key)


def prepare(case: Case, world: w.World, tmp: Path) -> tuple[list[str], dict[str, str]]:
    mapping = {**world.mapping(), "tmp": str(tmp)}
    for target, key in case.make:
        maker(key)(tmp, world, tmp / target)
    argv = [a.format(**mapping) for a in case.argv]
    env = {k: v.format(**mapping) for k, v in case.env}
    return argv, env


def run_case(case: Case, argv: list[str], env: dict[str, str], cwd: Path
             ) -> tuple[int | str, str, str]:
    if case.process:
        return _in_child(argv, env, cwd)
    return _in_process(argv, env, cwd)


def _in_child(argv: list[str], env: dict[str, str], cwd: Path) -> tuple[int | str, str, str]:
    try:
        proc = subprocess.run([sys.executable, "-m", "invehicle.cli", *argv], cwd=cwd,
                              capture_output=True, text=True, timeout=TIMEOUT_S,
                              env={**os.environ, **env})
    except subprocess.TimeoutExpired as exc:
        return f"hung for {TIMEOUT_S:g} s", str(exc.stdout or ""), str(exc.stderr or "")
    return proc.returncode, proc.stdout, proc.stderr


def _in_process(argv: list[str], env: dict[str, str], cwd: Path) -> tuple[int | str, str, str]:
    from invehicle.cli import main

    out, err = io.StringIO(), io.StringIO()
    handlers = {s: signal.getsignal(s) for s in _SIGNALS}
    threads = _torch_threads()
    saved_env = {k: os.environ.get(k) for k in env}
    here = os.getcwd()
    try:
        os.environ.update(env)
        os.chdir(cwd)
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err), \
                warnings.catch_warnings():
            warnings.resetwarnings()  # Python's defaults, as the CLI runs (pytest's: errors)
            warnings.simplefilter("default")
            for category in (DeprecationWarning, PendingDeprecationWarning, ImportWarning,
                             ResourceWarning):
                warnings.filterwarnings("ignore", category=category)
            try:
                code: int | str = main(argv)
            except SystemExit as exc:
                code = exc.code if isinstance(exc.code, int) else (0 if exc.code is None else 1)
            except BaseException:  # a bug: the test fails and shows it
                err.write(traceback.format_exc())
                code = "raised"
    finally:
        os.chdir(here)
        for key, value in saved_env.items():
            if value is None:
                os.environ.pop(key, None)
            else:
                os.environ[key] = value
        for sig, handler in handlers.items():
            signal.signal(sig, handler)
        if threads is not None:
            import torch
            torch.set_num_threads(threads)
    return code, out.getvalue(), err.getvalue()


def _torch_threads() -> int | None:
    if "torch" not in sys.modules:
        return None
    import torch
    return torch.get_num_threads()


# -- "no file changed" ----------------------------------------------------------------------------
def _digest(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def _tree(root: Path) -> dict[str, str]:
    out = {}
    for dirpath, _dirs, files in os.walk(root):
        for name in files:
            path = Path(dirpath) / name
            if path.is_symlink() and not path.exists():
                out[str(path)] = "dangling link"
            elif path.is_file():
                out[str(path)] = _digest(path)
    return out


def named_inputs(argv: list[str]) -> list[Path]:
    """Existing paths named on the command line (``--opt=PATH``, ``scheme:PATH`` too)."""
    found = []
    for arg in argv:
        for text in (arg, arg.partition("=")[2], arg.partition(":")[2]):
            if text and len(text) < 4096 and os.path.exists(text):
                found.append(Path(text))
    return found


def _stats(root: Path) -> dict[str, tuple[int, int, int]]:
    out = {}
    for dirpath, _dirs, files in os.walk(root):
        for name in files:
            path = Path(dirpath) / name
            if path.is_file():
                st = path.stat()
                out[str(path)] = (st.st_size, st.st_mtime_ns, st.st_ino)
    return out


def snapshot(tmp: Path, world: w.World, argv: list[str]) -> dict[str, object]:
    """SHA-256 of every file in the case's folder and of every input named on the command
    line; (size, mtime, inode) of the rest of the shared world and of the checkout's calib/,
    dbc/ and models/ (a write to them changes the stamp; hashing them per case would cost
    more than the cases)."""
    files = _tree(tmp)
    for path in named_inputs(argv):
        files.update(_tree(path) if path.is_dir() else {str(path): _digest(path)})
    repo = project_root()
    stamps = _stats(world.root)
    for folder in ("calib", "dbc", "models"):
        stamps.update(_stats(repo / folder))
    return {"files": files, "stamps": stamps}
