"""Datasets for the experiments: simulated worlds with truth, recorded logs, or scans.

An experiment takes a *dataset spec* and turns it into :class:`Frame` s, each a
scan with its ground truth when there is one:

* a built-in world name: ``"corridor"``, ``"laboratory"``, ``"office"``,
  ``"random_polygons"``; a ``"hokuyo:"`` prefix scans it with the 1081-beam
  Hokuyo UTM-30LX model instead of the SICK LMS200, and a ``"rangenoise:"``
  prefix adds a range-proportional noise term (1 cm per 10 m);
* ``"worlds"``: all four worlds;
* a path to a recorded log or bag (anything :func:`probseg.io.read_scans`
  reads), without truth;
* an iterable of :class:`~probseg.scan.Scan` or of ``(Scan, truth)`` pairs.

Everything simulated is seeded, so the same spec and seed give the same frames.
"""

from __future__ import annotations

import itertools
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterable, Iterator

import numpy as np

from ..errors import ConfigError
from ..scan import HOKUYO_UTM30LX, SICK_LMS200, Scan, SensorModel

__all__ = ["Frame", "WORLD_NAMES", "simulated_frames", "load_frames", "dataset_names"]

#: The built-in simulated worlds.
WORLD_NAMES = ("corridor", "laboratory", "office", "random_polygons")

_PREFIXES = ("hokuyo:", "rangenoise:")


@dataclass(frozen=True, eq=False)
class Frame:
    """One scan of a dataset.

    Attributes
    ----------
    scan : Scan
    truth : GroundTruth or None
        The simulator's truth; None for recorded data.
    dataset : str
        The spec that produced it.
    index : int
        Position in the dataset.
    """

    scan: Scan
    truth: Any
    dataset: str
    index: int


def _sensor_for(spec: str) -> tuple[str, SensorModel]:
    sensor = SICK_LMS200
    name = spec
    while name.startswith(_PREFIXES):
        if name.startswith("hokuyo:"):
            sensor = HOKUYO_UTM30LX.replace(sigma_range_per_metre=sensor.sigma_range_per_metre)
            name = name[len("hokuyo:"):]
        else:
            sensor = sensor.replace(sigma_range_per_metre=0.001, name=sensor.name + " + 1 mm/m")
            name = name[len("rangenoise:"):]
    return name, sensor


def _jittered(base: np.ndarray, n: int, rng: np.random.Generator, dx: float, dy: float, dyaw: float) -> np.ndarray:
    return base + np.column_stack(
        (rng.uniform(-dx, dx, n), rng.uniform(-dy, dy, n), rng.uniform(-dyaw, dyaw, n))
    )


def simulated_frames(world: str, n_scans: int, seed: int = 0, sensor: SensorModel | None = None) -> list[Frame]:
    """Seeded scans with ground truth of one built-in world.

    Parameters
    ----------
    world : str
        One of :data:`WORLD_NAMES`, optionally with the ``hokuyo:`` or
        ``rangenoise:`` prefix (see the module docstring).
    n_scans : int
        Number of scans, >= 1.
    seed : int
        Seeds poses, moving people, polygons and all sensor noise.
    sensor : SensorModel, optional
        Overrides the model the spec implies (not for ``random_polygons``,
        which always uses the Schaefer et al. sensor unless given).

    Notes
    -----
    The corridor is driven along :func:`probseg.sim.corridor_path`; the
    laboratory and office are scanned from seeded poses around the world's
    default pose (±0.3 m, ±0.4 m, ±15°); each random-polygon scan is a new
    polygon with 3 to 60 vertices, drawn uniformly. Schaefer et al. draw from
    :data:`probseg.sim.SCHAEFER_VERTEX_COUNTS` instead, up to 180 vertices,
    whose 2 beams per edge leave no wall that a per-wall rate can judge
    (docs/experiments.md, "The vertex counts of random_polygons").
    """
    from .. import sim

    if int(n_scans) != n_scans or n_scans < 1:
        raise ConfigError(f"n_scans must be a positive integer, got {n_scans!r}")
    n = int(n_scans)
    name, implied = _sensor_for(world)
    model = sensor if sensor is not None else implied
    rng = np.random.default_rng(seed)
    if name == "corridor":
        poses = sim.corridor_path(max(n, 2), rng)[:n]
        pairs: Iterable = sim.simulate_sequence(sim.corridor_world(), poses, model, rng)
    elif name == "laboratory":
        w = sim.laboratory_world()
        poses = _jittered(np.asarray(w.default_pose), n, rng, 0.3, 0.4, np.deg2rad(15))
        pairs = sim.simulate_sequence(w, poses, model, rng)
    elif name == "office":
        w = sim.office_world(rng)
        poses = _jittered(np.asarray(w.default_pose), n, rng, 0.3, 0.4, np.deg2rad(15))
        pairs = sim.simulate_sequence(w, poses, model, rng)
    elif name == "random_polygons":
        poly_sensor = sensor if sensor is not None else (
            sim.RANDOM_POLYGON_SENSOR if implied is SICK_LMS200 else implied
        )
        pairs = [
            sim.simulate_scan(w, w.default_pose, poly_sensor, rng)
            for w in (sim.random_polygon_world(int(rng.integers(3, 61)), rng) for _ in range(n))
        ]
    else:
        raise ConfigError(f"unknown world {world!r}; known: {', '.join(WORLD_NAMES)} (optionally 'hokuyo:' or 'rangenoise:' prefixed)")
    return [Frame(scan, truth, world, k) for k, (scan, truth) in enumerate(pairs)]


def dataset_names(spec: Any) -> list[Any]:
    """Expand ``"worlds"`` and comma-separated lists into single specs."""
    if isinstance(spec, str):
        parts = [p.strip() for p in spec.split(",") if p.strip()]
        out: list[Any] = []
        for p in parts:
            out.extend(WORLD_NAMES if p == "worlds" else [p])
        return out
    return [spec]


def load_frames(spec: Any, n_scans: int, seed: int = 0, *, stride: int | None = None) -> list[Frame]:
    """Frames of one dataset spec (see the module docstring).

    Parameters
    ----------
    spec : str, path or iterable
    n_scans : int
        At most this many scans. For a recorded log the scans are spread over
        the whole log with an even ``stride`` (every scan when the log is
        shorter), like the 20 random scans per log of Schaefer et al.
    seed : int
        For simulated worlds.
    stride : int, optional
        Take every ``stride``-th scan of a log instead.

    Raises
    ------
    ConfigError
        For an unknown name or a path that does not exist.
    """
    if isinstance(spec, (str, os.PathLike)):
        text = os.fspath(spec)
        name, _ = _sensor_for(text)
        if name in WORLD_NAMES:
            return simulated_frames(text, n_scans, seed)
        path = Path(text)
        if not path.exists():
            raise ConfigError(f"dataset {text!r} is neither a built-in world ({', '.join(WORLD_NAMES)}) nor an existing file")
        frames = _log_frames(path, n_scans, stride)
        if not frames:
            raise ConfigError(f"dataset {text!r} holds no scans")
        return frames
    frames = []
    for k, item in enumerate(itertools.islice(iter(spec), int(n_scans))):
        if isinstance(item, Scan):
            frames.append(Frame(item, None, "scans", k))
        elif isinstance(item, tuple) and len(item) == 2 and isinstance(item[0], Scan):
            frames.append(Frame(item[0], item[1], "scans", k))
        else:
            raise ConfigError(f"dataset item {k} is a {type(item).__name__}, not a Scan or a (Scan, truth) pair")
    if not frames:
        raise ConfigError("the dataset holds no scans")
    return frames


def _log_frames(path: Path, n_scans: int, stride: int | None) -> list[Frame]:
    from ..io import read_scans

    name = path.name
    if stride is None:
        total = sum(1 for _ in read_scans(path))
        stride = max(total // max(int(n_scans), 1), 1)
    scans: Iterator[Scan] = itertools.islice(iter(read_scans(path)), 0, None, int(stride))
    return [Frame(scan, None, name, k) for k, scan in enumerate(itertools.islice(scans, int(n_scans)))]
