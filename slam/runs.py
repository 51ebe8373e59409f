"""Repeated Rat-SLAM runs: what a run is, the run itself, and running many through Dask.

A run is a dictionary of parameters, JSON-able, which identifies it
(:func:`slam.runstore.run_id`)::

    {"trajectory": "T3",          # T1..T6 or a TUM/EuRoC file (readable by the workers)
     "seed": 7,                    # the flight's seed: world jitter and every sensor's noise
     "config": {...},              # Rat-SLAM tables of a config file (slam.config_file)
     "simulation": {...},          # its [simulation.*] tables: the simulated flight's ([imu], [gps], ...)
     "noise_scale": 1.0,           # every noise and drift of the IMU and GPS times this
     "flight_fraction": 1.0}       # fly the first fraction of the flight's duration

:func:`normalise_params` fills the defaults, so that a run of ``slam stats`` and the
nominal run of a ``slam sweep`` with the same seed are the same run.

:func:`run_one` is the seam: it maps parameters to ``{"metrics": ..., "counters": ...}``
(the run's scalar metrics, :attr:`slam.run_metrics.RunResult.metrics`, and its counters,
:meth:`hwsim.RunCounters.to_dict`), and :func:`run_many` maps it (or any function
of the same contract, e.g. a test's fake) over runs: serially in this process
(``workers=0``), on a :class:`dask.distributed.LocalCluster` (``workers=N``, the default
one per core) or on a running Dask scheduler (``scheduler="tcp://host:8786"``; its
workers need memslam installed and the trajectory files). Each finished run is appended
to the :class:`~slam.runstore.RunStore` as soon as it arrives; runs already there are
skipped, so the same call again completes a killed or failed sweep.

Dataset-level parameters (defined here):

- ``noise_scale`` s: every noise and drift sigma of the IMU and the GPS (white noise and
  Gauss-Markov drift; not their rates or drift frequencies) times s. The odometry's
  velocity noise is the GPS velocity noise (:mod:`slam.sensors`), so it scales too;
  s = 0 is the noise-free flight.
- ``flight_fraction`` f in (0, 1]: the whole flight is simulated and then cut at
  t0 + f (t_end - t0): frames, IMU, GPS and ground truth after the cut are dropped. The
  kept part is the same, sample for sample, as in the whole flight of the same seed.
"""

from __future__ import annotations

import math
import os
import sys
from dataclasses import fields, replace
from typing import Any, Callable, Iterable, Mapping, Sequence

from hwsim.support import MemslamError, ParameterError

from .errors import InputError
from .runstore import RunStore, run_id

__all__ = ["DEFAULT_PARAMS", "normalise_params", "run_one", "run_many", "RunsFailed", "ratslam_config",
           "simulation_config", "scale_sensor_noise", "first_fraction", "flight_for", "check_params"]

DEFAULT_PARAMS: dict[str, Any] = {"trajectory": "T1", "seed": 0, "config": {}, "simulation": {},
                                  "noise_scale": 1.0, "flight_fraction": 1.0}

RunFunction = Callable[[dict], Mapping[str, Any]]


class RunsFailed(MemslamError, RuntimeError):
    """Some runs raised; the others are recorded. The message is one line."""

    def __init__(self, message: str, failures: list[tuple[dict, str]]) -> None:
        super().__init__(message)
        self.failures = failures


def normalise_params(params: Mapping[str, Any]) -> dict[str, Any]:
    """The parameters with every default filled in and numbers in canonical types."""
    unknown = sorted(set(params) - set(DEFAULT_PARAMS))
    if unknown:
        raise ParameterError(f"run parameters: unknown key {unknown[0]!r} (known: {', '.join(DEFAULT_PARAMS)})")
    p = {**DEFAULT_PARAMS, **params}
    seed = p["seed"]
    if hasattr(seed, "item") and not isinstance(seed, (bool, float)):  # a numpy integer
        seed = seed.item()
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise ParameterError(f"run parameters: seed must be an integer >= 0, got {seed!r}")
    p["seed"] = seed
    p["trajectory"] = str(p["trajectory"])
    for name in ("config", "simulation"):
        if not isinstance(p[name], Mapping):
            raise ParameterError(f"run parameters: {name} must be a table, got {p[name]!r}")
        p[name] = {str(k): dict(v) if isinstance(v, Mapping) else v for k, v in p[name].items()}
    for name, lo, hi in (("noise_scale", 0.0, math.inf), ("flight_fraction", 0.0, 1.0)):
        v = p[name]
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            raise ParameterError(f"run parameters: {name} must be a number, got {v!r}")
        v = float(v)
        if name == "noise_scale" and v < lo:
            raise ParameterError(f"run parameters: noise_scale must be >= 0, got {v!r}")
        if name == "flight_fraction" and not lo < v <= hi:
            raise ParameterError(f"run parameters: flight_fraction must be in (0, 1], got {v!r}")
        p[name] = v
    return p


def ratslam_config(params: Mapping[str, Any]):
    """The :class:`~slam.run_config.RatSlamConfig` of a run (its ``config`` tables)."""
    from .run_config import ratslam_config_from_mapping

    return ratslam_config_from_mapping(params.get("config", {}), "run config")


def scale_sensor_noise(sim, scale: float):
    """``sim`` with every noise and drift sigma of [imu] and [gps] times ``scale``."""
    out = {}
    for table in ("imu", "gps"):
        base = getattr(sim, table)
        changes = {}
        for f in fields(base):
            if ("noise" in f.name or "drift" in f.name) and "frequency" not in f.name:
                v = getattr(base, f.name)
                changes[f.name] = tuple(scale * x for x in v) if isinstance(v, tuple) else scale * v
        out[table] = replace(base, **changes)
    return replace(sim, **out)


def simulation_config(params: Mapping[str, Any], config=None):
    """The simulated flight's config of a run: as ``slam run`` flies it for the run's
    Rat-SLAM config, with the run's ``simulation`` tables over it and ``noise_scale``."""
    from .run_config import simulation_config_for
    from .simconfig import simulation_config_from_mapping

    cfg = config if config is not None else ratslam_config(params)
    sim = simulation_config_from_mapping(params.get("simulation", {}), "run simulation", simulation_config_for(cfg))
    scale = float(params.get("noise_scale", 1.0))
    return sim if scale == 1.0 else scale_sensor_noise(sim, scale)


def first_fraction(dataset, fraction: float):
    """The first ``fraction`` of a flight's duration (see the module docstring)."""
    import numpy as np

    from .datasets import Dataset, GroundTruth
    from .sensors import AltimeterSamples, GpsSamples, ImuSamples, Odometry

    if not 0.0 < fraction <= 1.0:
        raise ParameterError(f"flight_fraction must be in (0, 1], got {fraction!r}")
    if fraction == 1.0:
        return dataset
    t = dataset.t_s
    t_cut = float(t[0] + fraction * (t[-1] - t[0])) + 1e-9
    n = int(np.searchsorted(t, t_cut, side="right"))
    if n < 2:
        raise ParameterError(f"flight_fraction {fraction:g} keeps {n} frame(s) of {dataset.name}; need at least 2")

    def cut(stream, cls):
        k = int(np.searchsorted(stream.t_s, t_cut, side="right"))
        return cls(*(a[:k] for a in stream))

    od = dataset.odometry
    meta = dict(dataset.metadata, flight_fraction=float(fraction))
    return Dataset(dataset.name, dataset.frames[:n], Odometry(od.t_s[:n], od.velocity_body_m_s[:n],
                                                              od.yaw_rate_rad_s[:n]),
                   cut(dataset.imu, ImuSamples), cut(dataset.gps, GpsSamples),
                   cut(dataset.ground_truth, GroundTruth),
                   None if dataset.down_frames is None else dataset.down_frames[:n], meta,
                   None if dataset.altimeter is None else cut(dataset.altimeter, AltimeterSamples))


def flight_for(params: Mapping[str, Any], config=None, progress: bool = False):
    """The simulated :class:`~slam.datasets.Dataset` of a run."""
    from .datasets import simulate

    p = normalise_params(params)
    ds = simulate(p["trajectory"], p["seed"], simulation_config(p, config), progress=progress)
    return first_fraction(ds, p["flight_fraction"])


def _scalars(metrics: Mapping[str, Any]) -> dict[str, Any]:
    return {k: v for k, v in metrics.items() if isinstance(v, (bool, int, float, str)) or v is None}


def run_one(params: Mapping[str, Any]) -> dict[str, Any]:
    """One Rat-SLAM run: simulate the flight of ``params``, run the loop, return
    ``{"metrics": scalar metrics, "counters": counters as a dict}``.

    A pure function of ``params`` (the same parameters give the same metrics, except
    ``wall_time_s`` and ``real_time_factor``): what :func:`run_many` maps.
    """
    from .loop import NetworkSilent
    from .ratslam import run_ratslam

    p = normalise_params(params)
    cfg = ratslam_config(p)
    flight = flight_for(p, cfg)
    try:
        result = run_ratslam(flight, cfg)
    except NetworkSilent as exc:   # a result: the pose cells stopped carrying a pose
        return silent_record(p, str(exc))
    return {"metrics": _scalars(result.metrics), "counters": result.counters.to_dict()}


def silent_record(params: Mapping[str, Any], message: str) -> dict[str, Any]:
    """The record of a run whose pose-cell network fell silent (``slam.loop.NetworkSilent``):
    no estimate, so ``rmse_m`` is None and ``network_silent`` says which network and when. The
    statistics leave such runs out and count them; a sweep counts a value where they are
    the majority as broken (:mod:`slam.sweep`)."""
    return {"metrics": {"trajectory": str(params.get("trajectory")), "rmse_m": None, "odometry_rmse_m": None,
                        "network_silent": message},
            "counters": None}


def finite_rmse(records: Sequence[Mapping[str, Any]]) -> tuple[list[float], int]:
    """The RMSEs of the records that have one, and how many fell silent (no RMSE)."""
    rmse = [r["metrics"].get("rmse_m") for r in records]
    ok = [float(x) for x in rmse if isinstance(x, (int, float)) and not isinstance(x, bool)]
    return ok, len(rmse) - len(ok)


def check_params(params_list: Sequence[Mapping[str, Any]]) -> list[dict]:
    """Normalise and validate every run before any is started: the trajectory exists, the
    configs and overrides are valid (one-line errors naming the key)."""
    from .trajectories import FlightParams, load_trajectory

    out, seen_traj, seen_cfg = [], set(), set()
    for params in params_list:
        p = normalise_params(params)
        if p["trajectory"] not in seen_traj:
            load_trajectory(p["trajectory"], FlightParams())
            seen_traj.add(p["trajectory"])
        key = run_id({"c": p["config"], "s": p["simulation"], "n": p["noise_scale"]})
        if key not in seen_cfg:
            simulation_config(p, ratslam_config(p))
            seen_cfg.add(key)
        out.append(p)
    return out


def _error_text(error: BaseException | str) -> str:
    """An exception as one line (type and message, at most 300 characters)."""
    text = error if isinstance(error, str) else f"{type(error).__name__}: {error}"
    return " ".join(str(text).split())[:300]


def _describe_failure(params: Mapping[str, Any], error: BaseException | str) -> str:
    return f"{params.get('trajectory')} seed {params.get('seed')}: {_error_text(error)}"


def _progress_bar(total: int, done: int, desc: str, enabled: bool):
    from tqdm import tqdm

    return tqdm(total=total, initial=done, desc=desc, unit="run", file=sys.stderr, disable=not enabled,
                smoothing=0.0, dynamic_ncols=True)


def _client(workers: int | None, scheduler: str | None, connect_timeout_s: float):
    """A Dask client and the cluster it owns (None for a scheduler given by address)."""
    import logging

    from distributed import Client, LocalCluster

    if scheduler is not None:
        try:
            return Client(scheduler, timeout=connect_timeout_s, set_as_default=False), None
        except Exception as exc:  # OSError, TimeoutError, ValueError for a malformed address
            msg = " ".join(str(exc).split()) or type(exc).__name__
            raise InputError(f"cannot reach the Dask scheduler at {scheduler} "
                             f"(within {connect_timeout_s:g} s): {msg[:200]}") from None
    n = workers if workers is not None else (os.cpu_count() or 1)
    # the scheduler serves HTTP whatever the dashboard: on a port of the system's choosing, on this
    # host only, or a second sweep beside a first warns that port 8787 is taken
    cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True, dashboard_address="127.0.0.1:0",
                           silence_logs=logging.ERROR)
    try:
        return Client(cluster, set_as_default=False), cluster
    except BaseException:
        cluster.close()
        raise


def run_many(params_list: Iterable[Mapping[str, Any]], store: RunStore, run: RunFunction | None = None,
             workers: int | None = None, scheduler: str | None = None, progress: bool = True,
             desc: str = "runs", connect_timeout_s: float = 10.0) -> list[dict]:
    """Run every parameter set not yet in ``store``; return all their records in order.

    ``workers=0`` runs serially in this process, ``workers=N`` on a LocalCluster of N
    single-threaded worker processes (default: one per core), ``scheduler`` on a running
    Dask scheduler. Each finished run is appended to ``store`` at once. If some runs
    raise, the others still finish and are recorded, and :class:`RunsFailed` is raised.
    """
    fn = run if run is not None else run_one
    if workers is not None and scheduler is not None:
        raise InputError("give the number of workers or a scheduler address, not both")
    if workers is not None and (isinstance(workers, bool) or not isinstance(workers, int) or workers < 0):
        raise InputError(f"workers must be an integer >= 0, got {workers!r}")
    plist = check_params(list(params_list))
    ids = [run_id(p) for p in plist]
    if len(set(ids)) != len(ids):
        raise InputError("the same run is asked for twice (same parameters and seed)")
    todo = [(rid, p) for rid, p in zip(ids, plist) if rid not in store]
    failures: list[tuple[dict, str]] = []
    client = cluster = None
    if todo and workers != 0:   # connect before showing progress: a bad address fails first
        client, cluster = _client(workers, scheduler, connect_timeout_s)
    bar = _progress_bar(len(plist), len(plist) - len(todo), desc, progress)

    def accept(p: dict, result: Any) -> None:
        if not isinstance(result, Mapping) or not isinstance(result.get("metrics"), Mapping):
            failures.append((p, "the run returned no metrics"))
            return
        store.append(p, result)
        bar.update(1)

    try:
        if client is not None:
            _run_dask(client, todo, fn, accept, failures)
        else:
            for rid, p in todo:
                try:
                    result = fn(dict(p))
                except Exception as exc:  # a run that crashes does not stop the others
                    failures.append((p, _error_text(exc)))
                    continue
                accept(p, result)
    finally:
        bar.close()
        if client is not None:
            client.close()
        if cluster is not None:
            cluster.close()
    if failures:
        first_p, first_msg = failures[0]
        raise RunsFailed(f"{len(failures)} of {len(todo)} runs failed (first: {_describe_failure(first_p, first_msg)}); "
                         f"the {len(todo) - len(failures)} that finished are recorded in {store.path}: "
                         f"run the same command again to retry the rest", failures)
    return store.records(ids)


def _run_dask(client, todo, fn, accept, failures) -> None:
    """Submit every run, record each as it completes (in completion order)."""
    from distributed import as_completed

    futures = {}
    try:
        for rid, p in todo:
            fut = client.submit(fn, dict(p), key=f"memslam-run-{rid}", pure=False)
            futures[fut.key] = (fut, p)
        for fut in as_completed([f for f, _ in futures.values()], loop=client.loop):
            p = futures[fut.key][1]
            if fut.status == "error":
                failures.append((p, _error_text(fut.exception())))
            elif fut.status == "cancelled":
                failures.append((p, "cancelled"))
            else:
                accept(p, fut.result())
            fut.release()
    finally:
        for fut, _ in futures.values():
            if not fut.done():
                fut.cancel()
