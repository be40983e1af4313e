"""The ``probseg`` command.

``probseg segment INPUT`` segments every scan of a CARMEN log (.log, .clf,
.gz), a ROS bag or an .npz file and writes one JSON object per scan (schema
in ``docs/output-schema.md``) to ``--out`` or stdout. ``probseg study NAME``
runs one of the thesis's experiments (``probseg.evaluate.experiments``) and
writes its table as CSV and Markdown and its figure as PNG (``docs/experiments.md``).
Errors are one line on stderr and a non-zero exit status, without a traceback.

This module imports only the standard library at the top, so that
``probseg --help`` answers at once; numpy, the readers and jax load when a
subcommand runs.
"""

from __future__ import annotations

import argparse
import itertools
import json
import sys
from typing import Any, Sequence

__all__ = ["main", "build_parser", "METHODS", "STUDIES"]

#: Registry names, spelt out here so that ``--help`` needs no import.
#: ``tests/test_cli.py`` checks that they equal ``probseg.segmenters.REGISTRY``.
METHODS = ("split_merge", "ransac", "split_ransac", "hough_revote", "hough_neighbour", "em")

#: Experiment names of ``probseg study``, spelt out for the same reason.
#: ``tests/test_cli_study.py`` checks that they equal
#: ``probseg.evaluate.experiments.EXPERIMENTS``.
STUDIES = ("uncertainty_vs_time", "sweeps", "comparison", "robustness", "consistency")

#: ``--sensor`` names -> attribute of :mod:`probseg.scan`.
SENSORS = {"sick_lms200": "SICK_LMS200", "hokuyo_utm30lx": "HOKUYO_UTM30LX"}

#: Exit status for an error in the input or the options.
EXIT_ERROR = 1
#: Exit status for a command-line usage error (as argparse uses).
EXIT_USAGE = 2


def _param(text: str) -> tuple[str, Any]:
    """``KEY=VALUE`` with VALUE read as JSON when it parses, else as a string."""
    key, sep, value = text.partition("=")
    if not sep or not key.isidentifier():
        raise argparse.ArgumentTypeError(f"expected KEY=VALUE, got {text!r}")
    try:
        return key, json.loads(value)
    except json.JSONDecodeError:
        return key, value


def _seed(text: str) -> int:
    """argparse type: a non-negative integer seed."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"invalid seed {text!r}: give a non-negative integer") from None
    if value < 0:
        raise argparse.ArgumentTypeError(f"invalid seed {value}: give a non-negative integer")
    return value


def build_parser() -> argparse.ArgumentParser:
    """The argument parser, with one subparser per subcommand."""
    parser = argparse.ArgumentParser(
        prog="probseg",
        description="Segment 2D laser scans into line segments with covariances.",
    )
    from . import __version__ as version  # the package __init__ is cheap to have loaded already

    parser.add_argument("--version", action="version", version=f"probseg {version}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True

    seg = sub.add_parser(
        "segment",
        help="segment every scan of a log and write JSON Lines",
        description="Segment every scan of INPUT and write one JSON object per scan "
        "(schema: docs/output-schema.md) to --out or stdout.",
    )
    seg.add_argument("input", metavar="INPUT", help="CARMEN log (.log, .clf, .gz), ROS bag (.bag, .db3, .mcap "
                     "or a rosbag2 folder) or .npz")
    seg.add_argument("--method", default="split_merge", choices=METHODS, help="segmenter (default split_merge)")
    seg.add_argument("--gate", default="euclidean", choices=("euclidean", "mahalanobis"),
                     help="gate for every thresholded decision (default euclidean: each stage's own threshold)")
    seg.add_argument("--alpha", type=float, default=None,
                     help="significance of the Mahalanobis gate (default 0.05; needs --gate mahalanobis)")
    seg.add_argument("--model-sigma", type=float, default=None,
                     help="extra sigma of the Mahalanobis gate, m (default 0.01)")
    seg.add_argument("--threshold", type=float, default=None,
                     help="one Euclidean threshold, m, for every stage instead of each stage's own default")
    seg.add_argument("--seed", type=_seed, default=0, help="random seed for RANSAC and EM (default 0)")
    seg.add_argument("--fit", default="tls", choices=("tls", "eif"), help="final line fit (default tls)")
    seg.add_argument("--outlier-filter", action=argparse.BooleanOptionalAction, default=None,
                     help="force the §4.2 outlier filter on or off (default: on for split_merge and em)")
    seg.add_argument("--param", type=_param, action="append", default=[], metavar="KEY=VALUE",
                     help="segmenter parameter (repeatable), VALUE as JSON, e.g. --param split_threshold=0.05")
    seg.add_argument("--out", default=None, metavar="FILE", help="JSON Lines output (default stdout; .gz gzips)")
    seg.add_argument("--plot", default=None, metavar="DIR", help="write one PNG per scan into DIR")
    seg.add_argument("--topic", default=None, help="ROS bag topic (default: the only LaserScan topic)")
    seg.add_argument("--sensor", default=None, choices=tuple(SENSORS),
                     help="noise model for logs and bags, which carry none (default: the reader's generic model; "
                     ".npz archives keep their own)")
    seg.add_argument("--sentinel", default=None, metavar="auto|none|VALUE",
                     help="CARMEN 'no return' reading, m (default auto: detected per log)")
    seg.add_argument("--limit", type=int, default=None, metavar="N", help="segment only the first N scans")
    seg.add_argument("--progress", action=argparse.BooleanOptionalAction, default=None,
                     help="progress bar on stderr (default: when stderr is a terminal)")
    seg.set_defaults(handler=_cmd_segment)

    study = sub.add_parser(
        "study",
        help="run one of the thesis's experiments and write its table and figure",
        description="Run the experiment NAME (docs/experiments.md), write NAME.csv, NAME.md and NAME.png "
        "into --out and print the Markdown table on stdout.",
    )
    study.add_argument("name", metavar="NAME", choices=STUDIES, help="one of: " + ", ".join(STUDIES))
    study.add_argument("--data", default=None, metavar="SPEC",
                       help="dataset: a built-in world (corridor, laboratory, office, random_polygons, worlds), "
                       "optionally hokuyo: or rangenoise: prefixed, a comma list, or a log path "
                       "(default: the study's own; robustness takes none)")
    study.add_argument("--out", default="study-output", metavar="DIR", help="output folder (default study-output)")
    study.add_argument("--full", action="store_true", help="the full study instead of the small one (slow)")
    study.add_argument("--scans", type=int, default=None, metavar="N",
                       help="scans per dataset (robustness: point clouds per inlier rate) instead of the size's default")
    study.add_argument("--seed", type=_seed, default=0, help="random seed (default 0)")
    study.add_argument("--methods", type=_methods, default=None, metavar="A,B",
                       help="comma-separated segmenters (default: the study's own)")
    study.add_argument("--progress", action=argparse.BooleanOptionalAction, default=None,
                       help="progress bar on stderr (default: when stderr is a terminal)")
    study.set_defaults(handler=_cmd_study)
    return parser


def _methods(text: str) -> tuple[str, ...]:
    """``a,b`` -> ``("a", "b")``, each a registered segmenter."""
    names = tuple(m.strip() for m in text.split(",") if m.strip())
    unknown = [m for m in names if m not in METHODS]
    if not names or unknown:
        raise argparse.ArgumentTypeError(
            f"unknown method(s) {', '.join(unknown) or repr(text)}; known: {', '.join(METHODS)}")
    return names


def _gate_from_args(args: argparse.Namespace) -> Any:
    from .errors import ConfigError
    from .gating import EuclideanGate, MahalanobisGate
    from .pipeline import DEFAULT_ALPHA, DEFAULT_MODEL_SIGMA

    if args.gate == "mahalanobis":
        if args.threshold is not None:
            raise ConfigError("--threshold is for --gate euclidean; the Mahalanobis gate takes --alpha")
        alpha = DEFAULT_ALPHA if args.alpha is None else args.alpha
        sigma = DEFAULT_MODEL_SIGMA if args.model_sigma is None else args.model_sigma
        return MahalanobisGate(alpha=alpha, model_sigma=sigma)
    if args.alpha is not None or args.model_sigma is not None:
        raise ConfigError("--alpha and --model-sigma need --gate mahalanobis")
    return None if args.threshold is None else EuclideanGate(threshold=args.threshold)


def _cmd_segment(args: argparse.Namespace) -> int:
    import numpy as np

    from .errors import ConfigError
    from .io import read_scans
    from .io.results import result_to_json
    from .pipeline import make_segmenter, segment_many

    if args.limit is not None and args.limit < 0:
        raise ConfigError(f"--limit must be >= 0, got {args.limit}")
    gate = _gate_from_args(args)
    segmenter = make_segmenter(args.method, **dict(args.param))
    scans = read_scans(args.input, **_reader_options(args))
    if args.limit is not None:
        scans = itertools.islice(scans, args.limit)
    progress = sys.stderr.isatty() if args.progress is None else args.progress
    plot_dir = None
    if args.plot is not None:
        from pathlib import Path

        plot_dir = Path(args.plot)
        plot_dir.mkdir(parents=True, exist_ok=True)

    out = sys.stdout if args.out in (None, "-") else _open_out(args.out)
    n = 0
    try:
        keep: list[Any] = []

        def remember(stream: Any) -> Any:
            # The plot needs the scan next to its result; hold one at a time.
            for scan in stream:
                keep[:] = [scan]
                yield scan

        results = segment_many(remember(scans), segmenter, gate=gate, rng=np.random.default_rng(args.seed),
                               outlier_filter=args.outlier_filter, fit=args.fit, progress=progress,
                               total=args.limit)
        for result in results:
            out.write(json.dumps(result_to_json(result, scan=keep[0]), allow_nan=False,
                                 separators=(",", ":")) + "\n")
            if plot_dir is not None:
                _plot_one(keep[0], result, plot_dir)
            n += 1
        out.flush()
    finally:
        if out is not sys.stdout:
            out.close()
    if args.out not in (None, "-"):
        print(f"probseg: {n} scans segmented with {args.method}, written to {args.out}", file=sys.stderr)
    elif n == 0:
        print(f"probseg: {args.input} holds no scans; nothing was written", file=sys.stderr)
    return 0


def _study_options(args: argparse.Namespace) -> dict[str, Any]:
    """Keyword arguments of the experiment ``args.name`` from the ``study`` options.

    ``--scans`` is ``n_scans``, except for ``robustness``, which draws its own
    point clouds: there it is ``n_seeds``, the clouds per inlier rate, and
    ``--data`` is an error.

    Raises
    ------
    ConfigError
        For ``--scans`` below 1 or ``--data`` with ``robustness``.
    """
    from .errors import ConfigError

    options: dict[str, Any] = {"size": "full" if args.full else "small", "seed": args.seed,
                               "progress": sys.stderr.isatty() if args.progress is None else args.progress}
    if args.scans is not None:
        if args.scans < 1:
            raise ConfigError(f"--scans must be >= 1, got {args.scans}")
        options["n_seeds" if args.name == "robustness" else "n_scans"] = args.scans
    if args.data is not None:
        if args.name == "robustness":
            raise ConfigError("robustness draws its own point clouds (thesis Fig. 69) and takes no --data")
        options["data"] = args.data
    if args.methods is not None:
        options["methods"] = args.methods
    return options


def _cmd_study(args: argparse.Namespace) -> int:
    from pathlib import Path

    from .errors import ConfigError
    from .evaluate.experiments import run_experiment
    from .evaluate.figures import save_figure

    table = run_experiment(args.name, **_study_options(args))
    if not len(table):
        # Only an empty dataset list gets here (``--data ","``); a table without rows has no figure.
        raise ConfigError(f"{args.name} produced no rows: --data {args.data!r} names no dataset")
    out = Path(args.out)
    paths = table.write(out)
    png = save_figure(table, out)
    sys.stdout.write(table.to_markdown())
    sys.stdout.flush()
    print(f"probseg: {args.name}: {len(table)} rows, written to {paths['csv']}, {paths['markdown']} and {png}",
          file=sys.stderr)
    return 0


def _reader_options(args: argparse.Namespace) -> dict[str, Any]:
    """Keyword arguments for ``read_scans``, checked against the input's format."""
    from . import scan as scan_module
    from .errors import ConfigError
    from .io import detect_format

    kind = detect_format(args.input)
    options: dict[str, Any] = {}
    if args.topic is not None:
        if kind != "rosbag":
            raise ConfigError(f"--topic is for ROS bags, but {args.input} is a {kind} file")
        options["topic"] = args.topic
    if args.sentinel is not None:
        if kind != "carmen":
            raise ConfigError(f"--sentinel is for CARMEN logs, but {args.input} is a {kind} file")
        text = args.sentinel.strip().lower()
        if text in ("auto", "none"):
            options["sentinel"] = None if text == "none" else "auto"
        else:
            try:
                options["sentinel"] = float(text)
            except ValueError:
                raise ConfigError(f"--sentinel must be auto, none or a number, got {args.sentinel!r}") from None
    if args.sensor is not None:
        if kind == "npz":
            raise ConfigError(f"--sensor is for logs and bags; {args.input} is an .npz archive with its own model")
        options["sensor"] = getattr(scan_module, SENSORS[args.sensor])
    return options


def _open_out(path: str) -> Any:
    if path.endswith(".gz"):
        import gzip

        return gzip.open(path, "wt", encoding="utf-8")
    return open(path, "w", encoding="utf-8", newline="\n")


def _plot_one(scan: Any, result: Any, plot_dir: Any) -> None:
    from .plot import plot_segments, save_figure

    title = f"scan {result.scan_index}: {result.method}, {result.n_segments} segments\ngate: {result.gate_description}"
    ax = plot_segments(scan, result, title=title)
    save_figure(ax, plot_dir / f"scan_{result.scan_index:05d}.png")


def _show_warning(message: Warning | str, category: type[Warning], filename: str, lineno: int,
                  file: Any = None, line: str | None = None) -> None:
    """Warnings as one line each, like the errors, without our source location."""
    print(f"probseg: warning: {message}", file=sys.stderr if file is None else file)


def main(argv: Sequence[str] | None = None) -> int:
    """Run the command line; returns the exit status.

    Parameters
    ----------
    argv : sequence of str, optional
        Arguments without the program name; ``sys.argv[1:]`` when omitted.
    """
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:  # --help, --version, or a usage error already printed
        return int(exc.code) if isinstance(exc.code, int) else (0 if exc.code is None else EXIT_USAGE)
    import warnings

    from .errors import ProbsegError

    try:
        with warnings.catch_warnings():
            warnings.showwarning = _show_warning
            return int(args.handler(args))
    except ProbsegError as exc:
        print(f"probseg: error: {exc}", file=sys.stderr)
        return EXIT_ERROR
    except BrokenPipeError:
        # The reader of stdout went away (``probseg segment ... | head``): stop quietly.
        import os

        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        return EXIT_ERROR
    except OSError as exc:
        where = f" {exc.filename}" if getattr(exc, "filename", None) else ""
        print(f"probseg: error: cannot access{where}: {exc.strerror or exc}", file=sys.stderr)
        return EXIT_ERROR
    except KeyboardInterrupt:
        print("probseg: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
