"""Many seeds of the lock-step evaluator (``invehicle sim drive --seeds A-B --jobs N``).

Each seed is one :class:`~invehicle.sim.lockstep.Lockstep` run, in its own worker process
(``spawn``: a fresh interpreter, torch single-threaded, OpenCV on one thread), so the results
are the same for any ``--jobs`` and the order of completion does not matter: the table and
the JSON list the seeds in the order given. Aggregates over seeds:

* mean autonomy (the mean of the seeds' PilotNet autonomy, as docs/results.md reports it);
* interventions in all, the distance scored (from each seed's first engagement) in all, the
  mean distance between interventions (km) and interventions per 10 km, both over the total;
* lateral offset while the kit steered: the mean of the seeds' mean and p95, the largest max.
"""

from __future__ import annotations

import logging
import math
import multiprocessing as mp
import sys
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import replace
from pathlib import Path

from ..errors import ConfigError
from .lockstep import Lockstep, LockstepConfig, score_distance

__all__ = ["parse_seeds", "run_seed", "run_seeds", "aggregate", "table_lines"]

log = logging.getLogger(__name__)

_MAX_SEEDS = 10_000


def parse_seeds(text: str) -> list[int]:
    """``1000-1019``, ``1000,1003,1010-1012`` or ``1000``: the seeds in the order given,
    without repeats; ConfigError (one line) otherwise."""
    seeds: list[int] = []
    for part in text.split(","):
        part = part.strip()
        first, dash, last = part.partition("-")
        try:
            lo = int(first)
            hi = int(last) if dash else lo
        except ValueError:
            raise ConfigError(f"--seeds {text!r}: expected seeds like 1000-1019 or "
                              "1000,1003") from None
        if lo < 0 or hi < lo:
            raise ConfigError(f"--seeds {text!r}: {part!r} is not a range of seeds >= 0")
        if len(seeds) + hi - lo + 1 > _MAX_SEEDS:
            raise ConfigError(f"--seeds {text!r}: more than {_MAX_SEEDS} seeds")
        seeds.extend(s for s in range(lo, hi + 1) if s not in seeds)
    return seeds


def run_seed(cfg: LockstepConfig, plots: str | None = None,
             progress: Callable[[float], None] | None = None) -> dict:
    """One seed (the workers' entry point); ``plots``: a folder for road.png and angles.png
    (``cfg.run_folder`` must then be set: angles.png is drawn from the run folder)."""
    run = Lockstep(cfg)
    result = run.run(progress)
    if plots is not None:
        result["plots"] = _plots(run, Path(plots))
    return result


def _plots(run: Lockstep, out: Path) -> dict[str, str]:
    """The demo's two figures (``invehicle demo``): the road with the driven path, and
    commanded vs measured angle from the runtime's run folder."""
    import numpy as np

    from ..runtime.report import plot_angles
    from ..vehicle.profile import load_profile
    from .sheets import write_map

    out.mkdir(parents=True, exist_ok=True)
    path = run.path
    write_map(out / "road.png", run.world.scene, np.asarray(path["x"]), np.asarray(path["y"]),
              float(max(path["s"], default=0.0)))
    plots = {"road": str(out / "road.png")}
    if run.cfg.run_folder is not None:
        who = run.cfg.controller or Path(run.cfg.checkpoint or "model").name
        plots["angles"] = str(plot_angles(
            run.cfg.run_folder, out / "angles.png", load_profile("dbw"),
            title=f"seed {run.cfg.seed} (lock-step, {who}): commanded vs measured angle"))
    return plots


def _init_worker(level: int) -> None:
    logging.basicConfig(level=level, format="%(levelname)s %(name)s: %(message)s")


def run_seeds(base: LockstepConfig, seeds: Sequence[int], *, jobs: int = 1,
              out: Path | None = None, plots: bool = False, record: Path | None = None,
              progress: bool = True) -> list[dict]:
    """Every seed of ``seeds`` with ``base``'s options, ``jobs`` at a time; results in the
    order of ``seeds``. ``out`` (with ``plots``) gets ``seed_S/{road,angles}.png`` and the
    runtime's run folder ``seed_S/run``; ``record`` gets one drive folder ``seed_S`` each."""
    from tqdm import tqdm

    if jobs < 1:
        raise ConfigError(f"--jobs must be at least 1, got {jobs}")
    tasks = []
    for seed in seeds:
        cfg = replace(base, seed=seed,
                      record=None if record is None else str(record / f"seed_{seed}"),
                      run_folder=str(out / f"seed_{seed}" / "run") if plots and out else None)
        cfg.check()
        tasks.append((cfg, str(out / f"seed_{seed}") if plots and out else None))
    results: dict[int, dict] = {}
    bar = tqdm(total=len(tasks), unit="seed", desc="sim drive", file=sys.stderr,
               disable=not progress)
    try:
        if jobs == 1 or len(tasks) == 1:
            for cfg, plot_dir in tasks:
                inner = tqdm(total=int(cfg.duration_s), unit="sim s", leave=False,
                             desc=f"seed {cfg.seed}", file=sys.stderr, disable=not progress)
                try:
                    results[cfg.seed] = run_seed(cfg, plot_dir, inner.update)
                finally:
                    inner.close()
                bar.update(1)
        else:
            ctx = mp.get_context("spawn")
            level = logging.getLogger().getEffectiveLevel()
            with ProcessPoolExecutor(min(jobs, len(tasks)), mp_context=ctx,
                                     initializer=_init_worker, initargs=(level,)) as pool:
                futures = {pool.submit(run_seed, cfg, plot_dir): cfg.seed
                           for cfg, plot_dir in tasks}
                for future in as_completed(futures):
                    results[futures[future]] = future.result()
                    bar.update(1)
    finally:
        bar.close()
    return [results[cfg.seed] for cfg, _ in tasks]


def aggregate(runs: Sequence[dict]) -> dict:
    """The figures over all seeds (see the module docstring)."""
    def offsets(key: str) -> list[float]:
        return [r["lateral_offset_m"][key] for r in runs
                if r["lateral_offset_m"].get(key) is not None]

    autonomy = [r["autonomy_pct"] for r in runs if r["autonomy_pct"] is not None]
    interventions = sum(int(r["interventions"]) for r in runs)
    scored = sum(float(r["scored_distance_m"]) for r in runs)
    means, p95s, maxes = offsets("mean_abs"), offsets("p95_abs"), offsets("max_abs")
    return {
        "seeds": len(runs), "mean_autonomy_pct": _mean(autonomy, 2),
        "min_autonomy_pct": round(min(autonomy), 2) if autonomy else None,
        "interventions": interventions,
        "interventions_by_reason": _sum_dicts(r["interventions_by_reason"] for r in runs),
        "scored_distance_km": round(scored / 1000.0, 3),
        **score_distance(scored, interventions),
        "lateral_offset_mean_abs_m": _mean(means, 4),
        "lateral_offset_p95_abs_m": _mean(p95s, 4),
        "lateral_offset_max_abs_m": round(max(maxes), 4) if maxes else None,
        "sim_s": round(sum(r["timing"]["sim_s"] for r in runs), 1),
        "wall_s": round(sum(r["timing"]["wall_s"] for r in runs), 1),
    }


def table_lines(runs: Sequence[dict], agg: dict) -> list[str]:
    """One row per seed and one for all of them (what ``sim drive`` prints)."""
    head = (f"{'seed':>6} {'autonomy':>9} {'interv.':>7} {'km':>7} {'km/interv.':>10} "
            f"{'per 10 km':>9} {'offset mean/p95/max (m)':>24} {'engaged':>8} {'wall s':>7}")
    lines = [head, "-" * len(head)]
    for r in runs:
        off = r["lateral_offset_m"]
        lines.append(
            f"{r['seed']:>6} {_pct(r['autonomy_pct']):>9} {r['interventions']:>7} "
            f"{r['scored_distance_m'] / 1000:>7.2f} {_num(r['km_per_intervention']):>10} "
            f"{_num(r['interventions_per_10km']):>9} "
            f"{_offsets(off.get('mean_abs'), off.get('p95_abs'), off.get('max_abs')):>24} "
            f"{_pct(r['runtime'].get('engaged_pct')):>8} {r['timing']['wall_s']:>7.1f}")
    lines.append("-" * len(head))
    lines.append(
        f"{'all':>6} {_pct(agg['mean_autonomy_pct']):>9} {agg['interventions']:>7} "
        f"{agg['scored_distance_km']:>7.2f} {_num(agg['km_per_intervention']):>10} "
        f"{_num(agg['interventions_per_10km']):>9} "
        f"{_offsets(agg['lateral_offset_mean_abs_m'], agg['lateral_offset_p95_abs_m'], agg['lateral_offset_max_abs_m']):>24} "  # noqa: E501
        f"{'':>8} {agg['wall_s']:>7.1f}")
    return lines


def _mean(values: Sequence[float], digits: int) -> float | None:
    return round(math.fsum(values) / len(values), digits) if values else None


def _sum_dicts(items) -> dict[str, int]:
    out: dict[str, int] = {}
    for item in items:
        for key, value in (item or {}).items():
            out[key] = out.get(key, 0) + int(value)
    return out


def _pct(value: float | None) -> str:
    return "n/a" if value is None else f"{value:.1f}%"


def _num(value: float | None) -> str:
    return "-" if value is None else f"{value:.2f}"


def _offsets(*values: float | None) -> str:
    return " / ".join("n/a" if v is None else f"{v:.2f}" for v in values)
