"""Run the ``vcan`` tests against a real SocketCAN vcan0, wherever one can be had.

Three cases, decided once per session:

* vcan0 exists here (a Linux host with the vcan module): the tests run directly.
* it does not, but the VM runner exists (``$INVEHICLE_VCAN_VM``, else
  ``../shared/tools/run-in-vcan-vm.sh`` beside the checkout): the whole group runs in ONE VM
  (a kernel with vcan, booted over this filesystem); each test here then reports the outcome
  of its twin inside the VM, so the results show in this session's summary.
* neither: the tests skip with a one-line reason.

``INVEHICLE_VCAN_VM=off`` forces the skip. Inside the VM the runner sets ``VCANVM_GUEST=1``.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import pytest

IFACE = os.environ.get("INVEHICLE_VCAN_IFACE", "vcan0")
REPO = Path(__file__).resolve().parents[2]
HERE = Path(__file__).resolve().parent
RESULTS_ENV = "INVEHICLE_VCAN_RESULTS"
VM_TIMEOUT_S = int(os.environ.get("INVEHICLE_VCAN_VM_TIMEOUT", "1500"))


def _runner() -> Path | None:
    env = os.environ.get("INVEHICLE_VCAN_VM")
    if env == "off":
        return None
    path = Path(env) if env else REPO.parent / "shared" / "tools" / "run-in-vcan-vm.sh"
    return path if path.is_file() and os.access(path, os.X_OK) else None


def _mode() -> str:
    if Path(f"/sys/class/net/{IFACE}").exists():
        return "direct"
    if os.environ.get("VCANVM_GUEST") == "1":
        return "skip"  # inside the VM but without the interface: nothing to defer to
    return "vm" if _runner() is not None else "skip"


MODE = _mode()


@dataclass
class _Outcome:
    outcome: str
    text: str


class VmGroup:
    """Runs the selected vcan tests once inside the VM and hands out their outcomes."""

    def __init__(self, nodeids: list[str]) -> None:
        self.nodeids = nodeids
        self.outcomes: dict[str, _Outcome] | None = None
        self.seconds = 0.0
        self.failure = ""

    def outcome(self, nodeid: str) -> _Outcome:
        if self.outcomes is None:
            self._run()
        assert self.outcomes is not None
        return self.outcomes.get(nodeid) or _Outcome(
            "failed", f"no result from the vcan VM for {nodeid}\n{self.failure}")

    def _run(self) -> None:
        out_dir = REPO / ".pytest_vcan"
        out_dir.mkdir(exist_ok=True)
        results = out_dir / f"results-{os.getpid()}.jsonl"
        results.unlink(missing_ok=True)
        env = {**os.environ, RESULTS_ENV: str(results), "VCANVM_RW": str(REPO),
               "VCANVM_TIMEOUT": str(VM_TIMEOUT_S), "VCANVM_QUIET": "1",
               "PYTHONDONTWRITEBYTECODE": "1"}
        cmd = [str(_runner()), sys.executable, "-m", "pytest", "-p", "no:cacheprovider",
               "-q", "--timeout=900", *self.nodeids]
        start = time.monotonic()
        proc = subprocess.run(cmd, cwd=REPO, env=env, capture_output=True, text=True,
                              timeout=VM_TIMEOUT_S + 120)
        self.seconds = time.monotonic() - start
        self.failure = (f"VM pytest exit {proc.returncode}\n--- stdout ---\n"
                        f"{proc.stdout[-4000:]}\n--- stderr ---\n{proc.stderr[-4000:]}")
        self.outcomes = _read_results(results)
        results.unlink(missing_ok=True)


def _read_results(path: Path) -> dict[str, _Outcome]:
    outcomes: dict[str, _Outcome] = {}
    if not path.exists():
        return outcomes
    for line in path.read_text().splitlines():
        rec = json.loads(line)
        prev = outcomes.get(rec["nodeid"])
        # a failure in setup/call/teardown wins over an earlier pass
        if prev is None or rec["outcome"] != "passed":
            if prev is None or prev.outcome == "passed":
                outcomes[rec["nodeid"]] = _Outcome(rec["outcome"], rec["text"])
    return outcomes


_GROUP: VmGroup | None = None


def pytest_collection_modifyitems(config, items):
    global _GROUP
    mine = [i for i in items if i.get_closest_marker("vcan") and HERE in Path(i.path).parents]
    if not mine:
        return
    if MODE == "skip":
        reason = (f"no {IFACE} here and no vcan VM runner (set INVEHICLE_VCAN_VM to "
                  f"run-in-vcan-vm.sh, or create {IFACE}: see README)")
        for item in mine:
            item.add_marker(pytest.mark.skip(reason=reason))
    elif MODE == "vm":
        _GROUP = VmGroup([i.nodeid for i in mine])


@pytest.hookimpl(tryfirst=True)
def pytest_pyfunc_call(pyfuncitem):
    if _GROUP is None or not pyfuncitem.get_closest_marker("vcan"):
        return None
    result = _GROUP.outcome(pyfuncitem.nodeid)
    if result.outcome == "passed":
        return True
    if result.outcome == "skipped":
        pytest.skip(f"skipped inside the vcan VM: {result.text}")
    pytest.fail(f"failed inside the vcan VM:\n{result.text}", pytrace=False)


def pytest_runtest_logreport(report):
    """Inside the VM: record each phase's outcome for the host session to pick up."""
    path = os.environ.get(RESULTS_ENV)
    if not path or os.environ.get("VCANVM_GUEST") != "1":
        return
    if report.when == "call" or report.outcome != "passed":
        text = report.longreprtext[-6000:] if report.outcome != "passed" else ""
        if report.outcome == "skipped" and isinstance(report.longrepr, tuple):
            text = str(report.longrepr[2])
        with open(path, "a") as fh:
            fh.write(json.dumps({"nodeid": report.nodeid, "outcome": report.outcome,
                                 "text": text}) + "\n")


def pytest_terminal_summary(terminalreporter):
    if _GROUP is not None and _GROUP.outcomes is not None:
        n = len(_GROUP.nodeids)
        terminalreporter.write_line(
            f"vcan: {n} test(s) ran inside one vcan VM in {_GROUP.seconds:.0f} s "
            f"(real SocketCAN {IFACE}; guest CPU emulated)")
    elif MODE == "direct":
        terminalreporter.write_line(f"vcan: tests ran directly on this host's {IFACE}")


@pytest.fixture(scope="session")
def vcan_iface() -> str:
    """The real SocketCAN interface the test runs against (inside the VM or on the host)."""
    return IFACE
