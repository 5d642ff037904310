"""Run the ``vcan`` tests against a real SocketCAN vcan0, wherever one can be had.

Three cases, decided once per session:

* vcan0 exists here (a Linux host with the vcan module): the tests run directly.
* it does not, but the VM runner exists (``$INVEHICLE_VCAN_VM``, else
  ``../shared/tools/run-in-vcan-vm.sh`` beside the checkout): the whole group runs in ONE VM
  (a kernel with vcan, booted over this filesystem). The guest's pytest serialises every test
  report (pytest's own report serialisation, as pytest-xdist does) into the session folder;
  this session replays them in place of running the tests, so tracebacks, skip reasons,
  captured output and durations show here as if the tests had run here.
* neither: the tests skip with a one-line reason.

``INVEHICLE_VCAN_VM=off`` forces the skip. Inside the VM the runner sets ``VCANVM_GUEST=1``.
The VM starts in the background as soon as collection has picked the group, so its minutes of
emulated CPU overlap the host's own tests (``INVEHICLE_VCAN_VM_BACKGROUND=0`` starts it only when
the first vcan test is reached, after the host's tests, as before). The VM runs at the lowest
CPU priority (``nice`` 19, ``INVEHICLE_VCAN_VM_NICE``), so it takes only what the host's own
tests leave idle; the guest's waits for its processes stretch with it (``helpers.patience_s``).
A session that ends early (``-x``, Ctrl-C) stops the VM. Knobs: ``INVEHICLE_VCAN_VM_TIMEOUT``
(s, default 2700) bounds the whole VM group: past it the VM is killed and every test without a
result fails saying so; ``INVEHICLE_VCAN_TEST_TIMEOUT`` (s, default 900) is the per-test timeout
inside the guest; ``INVEHICLE_VCAN_IFACE`` names another interface than vcan0.

The session folder (``.pytest_vcan/session-<pid>/``, git-ignored) holds the inputs built on the
host (:mod:`.assets`), the guest's reports, its temporary files and its full output
(``guest.log``). It is removed when every vcan test passed, and kept (its path printed in the
summary) when one did not.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import pytest
from _pytest.reports import TestReport

from .assets import BUILDERS, AssetUnavailable, build
from .helpers import DEADLINE_ENV, TEST_TIMEOUT_S
from .loop import ClosedLoop, checkpoint

IFACE = os.environ.get("INVEHICLE_VCAN_IFACE", "vcan0")
LOOP_IFACE = os.environ.get("INVEHICLE_VCAN_LOOP_IFACE", "vcan1")  # the closed loop's own bus
REPO = Path(__file__).resolve().parents[2]
HERE = Path(__file__).resolve().parent
WORK = REPO / ".pytest_vcan"
SESSION_ENV = "INVEHICLE_VCAN_SESSION"
# Backstops against a hung VM or test, not timing requirements: the emulated guest runs as
# slowly as the host's load makes it (the group took 730-920 s at host load 3-8 and 1,330 s
# with two busy loops on the 2-core host, past the earlier 900 s), so they are set well above.
VM_TIMEOUT_S = int(os.environ.get("INVEHICLE_VCAN_VM_TIMEOUT", "2700"))
IN_GUEST = os.environ.get("VCANVM_GUEST") == "1"
# Why in the background by default: the group is 5-13 min of emulated CPU that waits on nothing
# the host's tests do, and run after them it made the suite 17-28 min on the 2-core machine.
BACKGROUND = os.environ.get("INVEHICLE_VCAN_VM_BACKGROUND", "1") != "0"
VM_NICE = int(os.environ.get("INVEHICLE_VCAN_VM_NICE", "19"))  # the VM's CPU priority (nice)
_KEEP_FAILED = 3  # failed session folders kept for inspection; older ones are pruned


def _runner() -> Path | None:
    env = os.environ.get("INVEHICLE_VCAN_VM")
    if env == "off":
        return None
    path = Path(env) if env else REPO.parent / "shared" / "tools" / "run-in-vcan-vm.sh"
    return path if path.is_file() and os.access(path, os.X_OK) else None


def _mode() -> str:
    if Path(f"/sys/class/net/{IFACE}").exists():
        return "direct"
    if IN_GUEST:
        return "skip"  # inside the VM but without the interface: nothing to defer to
    return "vm" if _runner() is not None else "skip"


MODE = _mode()


def _session_dir() -> Path:
    """The guest uses the host's folder (passed down); a host session makes its own."""
    if IN_GUEST and os.environ.get(SESSION_ENV):
        return Path(os.environ[SESSION_ENV])
    return WORK / f"session-{os.getpid()}"


SESSION = _session_dir()


def _mark(event: str) -> None:
    """Inside the VM: note when ``event`` happened (wall clock; the guest's follows the host's)."""
    if IN_GUEST and os.environ.get(SESSION_ENV):
        with open(SESSION / "timeline.jsonl", "a") as fh:
            fh.write(json.dumps({"event": event, "t": time.time()}) + "\n")


_mark("pytest started")  # this conftest is loaded with pytest's start-up, before collection


class VmGroup:
    """Runs the selected vcan tests once inside the VM and hands out their reports."""

    def __init__(self, config: pytest.Config, items: list[pytest.Item]) -> None:
        self.config = config
        self.nodeids = [i.nodeid for i in items]
        self.assets = sorted({f for i in items for f in i.fixturenames if f in BUILDERS})
        self.reports: dict[str, list[TestReport]] | None = None
        self.seconds = 0.0
        self.build_s = 0.0
        self.rc: int | None = None
        self.launched = 0.0
        self.timeline = ""
        self.failure = ""
        self.log = SESSION / "guest.log"
        self.proc: subprocess.Popen | None = None
        self.thread: threading.Thread | None = None
        self.waited = 0.0  # how long the first vcan test waited for the group to finish
        self.cancelled = threading.Event()

    def start(self, background: bool) -> None:
        """Run the group in a thread now (``background``), or say so and run it when asked."""
        tr = self.config.pluginmanager.get_plugin("terminalreporter")
        if tr is not None:
            when = "in the background, beside the host's tests" if background else "now"
            tr.write_line(f"vcan: no {IFACE} here; running {len(self.nodeids)} test(s) in one "
                          f"vcan VM {when} (timeout {VM_TIMEOUT_S} s)")
        self.thread = threading.Thread(target=self._run, name="vcan-vm", daemon=True)
        if background:
            self.thread.start()

    def reports_for(self, item: pytest.Item) -> list[TestReport]:
        assert self.thread is not None
        if self.thread.ident is None:
            self.thread.start()  # not in the background: run it here, now
        if self.thread.is_alive():
            start = time.monotonic()
            self.thread.join()
            self.waited = time.monotonic() - start
        self.thread.join()  # finished: returns at once, and makes its writes visible here
        assert self.reports is not None
        return _complete(item, self.reports.get(item.nodeid, []), self.failure)

    def stop(self) -> None:
        """The session ends before the group was asked for: stop the VM and the thread."""
        self.cancelled.set()
        if self.proc is not None and self.proc.poll() is None:
            self.proc.terminate()  # the runner's trap kills its QEMU
            try:
                self.proc.wait(timeout=30)
            except subprocess.TimeoutExpired:
                self.proc.kill()
        if self.thread is not None and self.thread.ident is not None:
            self.thread.join(timeout=60)

    def _run(self) -> None:
        try:
            self._run_vm()
        except Exception as exc:  # the thread must leave a verdict for every vcan test
            self.rc = self.rc if self.rc is not None else 125
            self.reports = self.reports if self.reports is not None else {}
            self.failure = f"the vcan VM group could not run: {type(exc).__name__}: {exc}"

    def _run_vm(self) -> None:
        SESSION.mkdir(parents=True, exist_ok=True)
        start = time.monotonic()
        self._build_assets()
        self.build_s = time.monotonic() - start
        results = SESSION / "reports.jsonl"
        results.unlink(missing_ok=True)
        # Only the session folder is mounted read-write: the rest of the repository (sources,
        # the venv through the host root) comes through the runner's read-only share, which
        # the guest kernel caches; the writable share is uncached (cache=mmap), and every
        # import from it is a round trip to the host, ~10x slower at guest start-up.
        env = {**os.environ, SESSION_ENV: str(SESSION), "VCANVM_RW": str(SESSION),
               "VCANVM_IFACES": f"{IFACE} {LOOP_IFACE}",
               "VCANVM_TIMEOUT": str(VM_TIMEOUT_S), "VCANVM_QUIET": "1",
               # when the VM will be killed (Unix epoch; the guest's clock follows the host's):
               # the closed loop waits for the runtime's start-up as long as the group allows
               DEADLINE_ENV: str(time.time() + VM_TIMEOUT_S),
               "PYTHONDONTWRITEBYTECODE": "1",
               # the guest kernel's IO-APIC timer check counts ticks in a busy-wait; a niced,
               # emulated guest on a loaded host misses them and the kernel panics at boot
               # ("IO-APIC + timer doesn't work", seen 2026-12-22 with one core kept busy)
               "VCANVM_APPEND": f"{os.environ.get('VCANVM_APPEND', '')} no_timer_check".strip()}
        # plugins the group does not use cost seconds each at the guest's emulated speed
        # niced: the group's timing checks are bounded by what the guest itself measured, so
        # it can live on the CPU the host's tests leave idle; the host's full-load tests lost
        # 9% of their datagrams when the VM competed with them as an equal
        cmd = ["nice", "-n", str(VM_NICE), str(_runner()), sys.executable, "-m", "pytest",
               "-q", "-rN",
               "-p", "no:cacheprovider", "-p", "no:hypothesispytest", "-p", "no:pytest_cov",
               f"--timeout={TEST_TIMEOUT_S}", f"--basetemp={SESSION / 'guest-tmp'}",
               *self.nodeids]
        (SESSION / "timeline.jsonl").unlink(missing_ok=True)
        self.launched = time.time()
        start = time.monotonic()
        if self.cancelled.is_set():
            self.reports, self.rc, self.failure = {}, 130, "the session ended before the group ran"
            return
        with open(self.log, "w") as out:
            proc = subprocess.Popen(cmd, cwd=REPO, env=env, stdout=out,
                                    stderr=subprocess.STDOUT)
            self.proc = proc
            if self.cancelled.is_set():  # stop() ran between the check above and the start
                proc.terminate()
            try:
                # the runner kills the VM at VCANVM_TIMEOUT; this is the backstop for the runner
                self.rc = proc.wait(timeout=VM_TIMEOUT_S + 60)
            except subprocess.TimeoutExpired:
                proc.terminate()  # the runner's trap kills its QEMU
                try:
                    proc.wait(timeout=30)
                except subprocess.TimeoutExpired:
                    proc.kill()
                    proc.wait()
                self.rc = 124
        self.seconds = time.monotonic() - start
        self.reports = _read_reports(self.config, results)
        self.failure = self._explain()
        self.timeline = self._phases()

    def _build_assets(self) -> None:
        for name in self.assets:
            try:
                build(name, SESSION / "assets")
            except AssetUnavailable:
                pass  # recorded; the guest fixture skips with the reason

    def _explain(self) -> str:
        """Why a test has no result: how the VM run ended, the guest's last output, the log."""
        if self.rc == 124:
            why = (f"the vcan VM group timed out after {VM_TIMEOUT_S} s and was killed "
                   f"(INVEHICLE_VCAN_VM_TIMEOUT)")
        elif self.rc == 125:
            why = "the vcan VM itself failed to boot or run (runner exit 125)"
        else:
            why = f"the guest pytest exited {self.rc} without a result for this test"
        tail = self.log.read_text(errors="replace")[-3000:] if self.log.is_file() else ""
        return f"{why}\n--- last guest output ({self.log}) ---\n{tail}"

    def _phases(self) -> str:
        """Where the group's time went, from the guest's timeline (empty if it has none)."""
        path = SESSION / "timeline.jsonl"
        if not path.is_file():
            return ""
        marks = {}
        for line in path.read_text().splitlines():
            rec = json.loads(line)
            marks.setdefault(rec["event"], rec["t"])
        points = [("VM boot and Python/pytest start-up", marks.get("pytest started")),
                  ("collection", marks.get("collected")), ("tests", marks.get("finished"))]
        out, last = [], self.launched
        for label, t in points:
            if t is None:
                break
            out.append(f"{label} {t - last:.0f} s")
            last = t
        rest = self.launched + self.seconds - last
        out.append(f"shutdown {rest:.0f} s" if "finished" in marks else
                   f"then {rest:.0f} s until the VM stopped")
        return ", ".join(out)

    @property
    def all_passed(self) -> bool:
        return self.reports is not None and self.rc == 0 and all(
            r.outcome != "failed" for reps in self.reports.values() for r in reps) and all(
            n in self.reports for n in self.nodeids)


def _read_reports(config: pytest.Config, path: Path) -> dict[str, list[TestReport]]:
    reports: dict[str, list[TestReport]] = {}
    if not path.exists():
        return reports
    for line in path.read_text().splitlines():
        try:
            data = json.loads(line)
        except json.JSONDecodeError:  # the VM was killed mid-write
            continue
        report = config.hook.pytest_report_from_serializable(config=config, data=data)
        if isinstance(report, TestReport):
            reports.setdefault(report.nodeid, []).append(report)
    return reports


def _complete(item: pytest.Item, got: list[TestReport], failure: str) -> list[TestReport]:
    """The guest's reports for ``item``, plus a failed call where the guest never finished it."""
    phases = {r.when for r in got}
    finished = "call" in phases or any(r.outcome != "passed" for r in got if r.when == "setup")
    out = list(got)
    if not finished:
        if "setup" not in phases:
            out.append(_report(item, "setup", "passed", None))
        out.append(_report(item, "call", "failed", f"no result from the vcan VM: {failure}"))
    if "teardown" not in phases:
        out.append(_report(item, "teardown", "passed", None))
    return out


def _report(item: pytest.Item, when: str, outcome: str, text: str | None) -> TestReport:
    return TestReport(item.nodeid, item.location, {k: 1 for k in item.keywords}, outcome, text,
                      when)


_GROUP: VmGroup | None = None
_DIRECT = {"selected": 0, "failed": 0}  # direct mode (vcan0 on this host)
_CONFIG: list[pytest.Config] = []  # for serialising reports (a report does not carry it)


def pytest_configure(config):
    _CONFIG.append(config)


@pytest.hookimpl(trylast=True)
def pytest_collection_modifyitems(config, items):
    """Skip or group the vcan tests; last, so -k/-m deselection has already happened."""
    global _GROUP
    mine = [i for i in items if i.get_closest_marker("vcan") and HERE in Path(i.path).parents]
    if not mine:
        return
    if MODE == "skip":
        why = ("INVEHICLE_VCAN_VM=off" if os.environ.get("INVEHICLE_VCAN_VM") == "off"
               else "no vcan VM runner (set INVEHICLE_VCAN_VM to run-in-vcan-vm.sh)")
        reason = f"no {IFACE} here and {why}; to create {IFACE} see docs/vcan.md"
        for item in mine:
            item.add_marker(pytest.mark.skip(reason=reason))
    elif MODE == "vm":
        _GROUP = VmGroup(config, mine)
        _GROUP.start(background=BACKGROUND and not config.option.collectonly)
        if config.pluginmanager.hasplugin("timeout"):
            # The whole group runs inside the first item's protocol: give it the group's
            # bound (plus the backstop), not the per-test timeout of this host session.
            limit = pytest.mark.timeout(VM_TIMEOUT_S + 120)
            for item in mine:
                item.add_marker(limit)
    else:  # the tests run in this process (the guest, or a host with vcan0)
        if not IN_GUEST:
            _DIRECT["selected"] = len(mine)
        _order(items, mine)


@pytest.hookimpl(tryfirst=True)
def pytest_runtest_protocol(item, nextitem):
    """On the host in VM mode: report the guest's outcome instead of running the test here."""
    if _GROUP is None or item.nodeid not in _GROUP.nodeids:
        return None
    item.ihook.pytest_runtest_logstart(nodeid=item.nodeid, location=item.location)
    for report in _GROUP.reports_for(item):
        item.ihook.pytest_runtest_logreport(report=report)
    item.ihook.pytest_runtest_logfinish(nodeid=item.nodeid, location=item.location)
    return True


def pytest_runtest_logreport(report):
    """Inside the VM: append each phase's report for the host session to replay."""
    if report.failed:
        _DIRECT["failed"] += 1
    if not IN_GUEST or not os.environ.get(SESSION_ENV):
        return
    config = _CONFIG[0]
    data = config.hook.pytest_report_to_serializable(config=config, report=report)
    with open(SESSION / "reports.jsonl", "a") as fh:
        fh.write(json.dumps(data) + "\n")
        fh.flush()


def pytest_collection_finish(session):
    _mark("collected")


def pytest_sessionfinish(session):
    if IN_GUEST:
        _mark("finished")
        return
    if _GROUP is not None and _GROUP.reports is None:
        _GROUP.stop()  # -x, Ctrl-C or a deselecting plugin: the group's tests were never reached
    if not SESSION.exists():
        return
    keep = (_GROUP is not None and not _GROUP.all_passed) or (
        _GROUP is None and _DIRECT["failed"] > 0)
    if not keep:
        shutil.rmtree(SESSION, ignore_errors=True)
    _prune_failed()


def pytest_terminal_summary(terminalreporter):
    lines = _measurements(terminalreporter)
    if _GROUP is not None and _GROUP.reports is not None:
        n = len(_GROUP.nodeids)
        phases = _GROUP.timeline or "no timeline from the guest"
        terminalreporter.write_line(
            f"vcan: {n} test(s) ran inside one vcan VM in {_GROUP.seconds:.0f} s ({phases}); "
            f"inputs built on the host in {_GROUP.build_s:.0f} s before; real SocketCAN {IFACE}, "
            f"guest CPU emulated; {'in the background, ' if BACKGROUND else ''}the host waited "
            f"{_GROUP.waited:.0f} s for it")
        if not _GROUP.all_passed:
            terminalreporter.write_line(f"vcan: guest output and files kept in {SESSION}")
    elif _DIRECT["selected"]:
        terminalreporter.write_line(f"vcan: {_DIRECT['selected']} test(s) ran directly on this "
                                    f"host's {IFACE}")
    for line in lines:
        terminalreporter.write_line(f"vcan: {line}")


def _measurements(terminalreporter) -> list[str]:
    """What the vcan tests measured (``record_property("vcan", ...)``), in test order."""
    out = []
    for key in ("passed", "failed"):
        for rep in terminalreporter.stats.get(key, []):
            if getattr(rep, "when", None) == "call":
                out += [str(v) for k, v in rep.user_properties if k == "vcan"]
    return out


def _prune_failed() -> None:
    """Keep the newest few folders of finished sessions; running sessions' folders stay."""
    finished = [f for f in WORK.glob("session-*") if not _running_elsewhere(f)]
    finished.sort(key=lambda f: f.stat().st_mtime, reverse=True)
    for folder in finished[_KEEP_FAILED:]:
        shutil.rmtree(folder, ignore_errors=True)


def _running_elsewhere(folder: Path) -> bool:
    """The folder belongs to another pytest session that is still running."""
    try:
        pid = int(folder.name.split("-", 1)[1])
    except ValueError:
        return False
    if pid == os.getpid():
        return False
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


# -- fixtures (they run where the tests run: in the guest, or directly on a host with vcan0) ----

@pytest.fixture(scope="session")
def vcan_iface() -> str:
    """The real SocketCAN interface the test runs against (inside the VM or on the host)."""
    return IFACE


def _asset(name: str) -> dict:
    try:
        return build(name, SESSION / "assets")
    except AssetUnavailable as exc:
        pytest.skip(str(exc))


@pytest.fixture(scope="session")
def rav4_slice() -> dict:
    """The first seconds of the real Toyota log (both channels) as a plain candump file."""
    return _asset("rav4_slice")


@pytest.fixture(scope="session")
def sim_drive() -> dict:
    """A drive folder from ``invehicle sim generate`` (can.log: SteerReport1, VehicleVelocity)."""
    return _asset("sim_drive")


@pytest.fixture(scope="session")
def fullload_log() -> dict:
    """30 s of 7,407 frames/s: the dbw vehicle-state messages at their rates plus filler."""
    return _asset("fullload_log")


@pytest.fixture(scope="session")
def closed_loop(tmp_path_factory):
    """The runtime and the plant on their own vcan interface, running in the background."""
    if not Path(f"/sys/class/net/{LOOP_IFACE}").exists():
        pytest.skip(f"the closed loop runs on a second interface, {LOOP_IFACE}, absent here "
                    f"(create it like vcan0, or set INVEHICLE_VCAN_LOOP_IFACE)")
    model = checkpoint()
    if model is None:
        pytest.skip("no model checkpoint in models/ for invehicle run to load")
    socks = Path(tempfile.mkdtemp(prefix="vcanloop-"))  # a local filesystem: 9p has no sockets
    loop = ClosedLoop(LOOP_IFACE, tmp_path_factory.mktemp("closed_loop"), model, socks)
    try:
        loop.start()
        yield loop
    finally:
        loop.close()
        shutil.rmtree(socks, ignore_errors=True)


# Tests that measure timing run first, on a guest with nothing else running; the closed loop
# starts with the first test after them (its start-up takes minutes in the emulated guest and
# loads a vCPU) and is judged last, so the tests in between run while it starts.
_TIMING_FIRST = ("test_replay_real_log.py", "test_fullload_vcan.py")
_LOOP = {"selected": False}


def _rank(item: pytest.Item) -> int:
    if "closed_loop" in getattr(item, "fixturenames", ()):
        return 2
    return 0 if Path(item.path).name in _TIMING_FIRST else 1


def _order(items: list[pytest.Item], mine: list[pytest.Item]) -> None:
    """Reorder the vcan items in place (by :func:`_rank`, stable); other items keep theirs."""
    slots = [k for k, item in enumerate(items) if item in set(mine)]
    for k, item in zip(slots, sorted((items[k] for k in slots), key=_rank), strict=True):
        items[k] = item
    _LOOP["selected"] = any(_rank(i) == 2 for i in mine)


@pytest.fixture(autouse=True)
def _closed_loop_starts_early(request):
    """Start the closed loop with the first test after the timing tests, if it is selected."""
    if _LOOP["selected"] and _rank(request.node) == 1:
        try:
            request.getfixturevalue("closed_loop")
        except (Exception, pytest.skip.Exception):
            pass  # pytest keeps the outcome; the closed-loop test reports it itself
