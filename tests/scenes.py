"""Scenes and checks shared by the segmenter tests (Split & Merge, RANSAC, Hough, EM)."""

from __future__ import annotations

import numpy as np

from probseg.gaussian import ScanPoints
from probseg.geometry import Line
from probseg.sim import scan_walls

#: A room seen from inside (right, far, left wall) with a box in it.
ROOM = [((-1, -3), (6, -3)), ((6, -3), (6, 3)), ((6, 3), (-1, 3)),
        ((3.0, 0.5), (3.6, 0.5)), ((3.6, 0.5), (3.6, 1.1)), ((3.6, 1.1), (3.0, 1.1)), ((3.0, 1.1), (3.0, 0.5))]
ROOM_LINES = {0: Line.from_params(3.0, -np.pi / 2), 1: Line.from_params(6.0, 0.0),
              2: Line.from_params(3.0, np.pi / 2), 6: Line.from_params(3.0, 0.0)}
#: An L-shaped corner whose far wall has a door gap (walls 1 and 2 are collinear).
DOOR = [((0.3, -2.0), (4.2, -2.0)), ((4.2, -2.0), (4.2, 0.4)), ((4.2, 1.3), (4.2, 3.5))]


#: The beams of a SICK LMS200 at 0.5°, from -90° to +90°.
SICK_ANGLES = -np.pi / 2 + np.deg2rad(0.5) * np.arange(361)


def polygon_scan(edges, rng=None, angles=SICK_ANGLES):
    """Points of a SICK scan of line segments, and the segment each beam hit (-1: none)."""
    return scan_walls(edges, rng, angles=angles, max_range=np.inf)


def rectangle(x0, y0, x1, y1):
    c = [(x0, y0), (x1, y0), (x1, y1), (x0, y1)]
    return [(c[i], c[(i + 1) % 4]) for i in range(4)]


#: An 8 m x 6 m room seen from inside, with a 0.8 m box (Split & Merge and RANSAC tests).
BOX_ROOM = rectangle(-2.0, -3.0, 6.0, 3.0) + rectangle(2.5, 0.5, 3.3, 1.3)
#: Two 8 m walls meeting at a right angle.
L_CORNER = [((3.0, -5.0), (3.0, 3.0)), ((3.0, 3.0), (-5.0, 3.0))]


def scan_points(walls: list, rng: np.random.Generator, n: int = 361, shift=(0.0, 0.0)) -> tuple[ScanPoints, np.ndarray]:
    """A SICK LMS200 scan of the walls (moved by -shift): points and the wall id of each point."""
    moved = [((a[0] - shift[0], a[1] - shift[1]), (b[0] - shift[0], b[1] - shift[1])) for a, b in walls]
    ang = -np.pi / 2 + np.arange(n) * np.pi / (n - 1)
    pts, hit = scan_walls(moved, rng, angles=ang, max_range=8.1)
    return pts, hit[pts.indices]


def wall_box_wall(n_beyond: int) -> ScanPoints:
    """A wall at y = 2 seen on both sides of a box at y = 1 in front of it, in beam order.

    Beams 0-11 hit the wall left of the box, the next 6 the box, the last
    ``n_beyond`` the wall again: the wall's line crosses the scan twice.
    """
    from probseg.scan import SICK_LMS200

    left = np.column_stack((np.linspace(2.0, 0.5, 12), np.full(12, 2.0)))
    box = np.column_stack((np.linspace(0.25, -0.25, 6), np.full(6, 1.0)))
    right = np.column_stack((np.linspace(-0.6, -1.2, n_beyond), np.full(n_beyond, 2.0)))
    xy = np.vstack((left, box, right))
    r, phi = np.hypot(xy[:, 0], xy[:, 1]), np.arctan2(xy[:, 1], xy[:, 0])
    return ScanPoints.from_polar(r, phi, SICK_LMS200.polar_covariances(r))


def wall_points(pts: ScanPoints, wid: np.ndarray, wall: int) -> np.ndarray:
    return pts.indices[wid == wall]


def covering_group(grouping, beams: np.ndarray, share: float = 0.9):
    """The first group that holds at least ``share`` of the beams, or None."""
    for g in grouping.groups:
        if np.isin(beams, g.indices).mean() >= share:
            return g
    return None


def assert_runs_pure(grouping, pts: ScanPoints, wid: np.ndarray, min_points: int = 5, max_gap: int = 3) -> None:
    """Every run of a group (beam gaps <= max_gap) long enough to survive
    postprocessing holds one wall, except up to two corner points at its ends."""
    for g in grouping.groups:
        walls = wid[pts.positions_of(g.indices)]
        cuts = np.flatnonzero(np.diff(g.indices) > max_gap) + 1
        for run in np.split(np.arange(g.indices.size), cuts):
            if run.size < min_points:
                continue
            w = walls[run]
            major = np.bincount(w[w >= 0]).argmax()
            foreign = np.flatnonzero(w != major)
            assert foreign.size <= 2, (g.indices[run], w)
            assert np.all((foreign <= 1) | (foreign >= run.size - 2)), (g.indices[run], w)
