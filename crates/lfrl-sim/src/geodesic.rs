//! Shortest paths on the static map for SPL: an inflated occupancy grid, A* with 16 neighbours
//! and greedy line-of-sight shortcuts (string pulling) of the grid path.

use std::cmp::Ordering;
use std::collections::BinaryHeap;

use crate::arena::{ArenaSpec, bounding_box};
use crate::robot::ROBOT_RADIUS;
use crate::world::World;

/// Grid cell side, m.
pub(crate) const CELL: f64 = 0.05;

/// A cell offset `(dx, dy)`.
type Offset = (i64, i64);

/// Moves of the 16-neighbourhood with the cells each move sweeps besides its end cell.
pub(crate) const MOVES: [(Offset, &[Offset]); 16] = [
    ((1, 0), &[]),
    ((-1, 0), &[]),
    ((0, 1), &[]),
    ((0, -1), &[]),
    ((1, 1), &[(1, 0), (0, 1)]),
    ((1, -1), &[(1, 0), (0, -1)]),
    ((-1, 1), &[(-1, 0), (0, 1)]),
    ((-1, -1), &[(-1, 0), (0, -1)]),
    ((2, 1), &[(1, 0), (1, 1)]),
    ((2, -1), &[(1, 0), (1, -1)]),
    ((-2, 1), &[(-1, 0), (-1, 1)]),
    ((-2, -1), &[(-1, 0), (-1, -1)]),
    ((1, 2), &[(0, 1), (1, 1)]),
    ((-1, 2), &[(0, 1), (-1, 1)]),
    ((1, -2), &[(0, -1), (1, -1)]),
    ((-1, -2), &[(0, -1), (-1, -1)]),
];

/// Free cells of the static map for a disc robot of radius [`ROBOT_RADIUS`].
pub(crate) struct OccupancyGrid {
    origin: [f64; 2],
    nx: usize,
    ny: usize,
    free: Vec<bool>,
}

/// A cell in a min-heap on `estimate` (A* here, Dijkstra in the planner).
#[derive(PartialEq)]
pub(crate) struct Candidate {
    pub(crate) estimate: f64,
    pub(crate) cell: usize,
}

impl Eq for Candidate {}

impl Ord for Candidate {
    fn cmp(&self, other: &Candidate) -> Ordering {
        // Min-heap on the estimate; ties broken by cell index for determinism.
        other.estimate.total_cmp(&self.estimate).then_with(|| other.cell.cmp(&self.cell))
    }
}

impl PartialOrd for Candidate {
    fn partial_cmp(&self, other: &Candidate) -> Option<Ordering> {
        Some(self.cmp(other))
    }
}

impl OccupancyGrid {
    /// Rasterises the walls' bounding box; a cell is free when its centre is farther than
    /// [`ROBOT_RADIUS`] from every wall and static obstacle.
    pub(crate) fn new(world: &World, arena: &ArenaSpec) -> OccupancyGrid {
        let [min, max] = bounding_box(&arena.walls);
        let origin = [f64::from(min[0]), f64::from(min[1])];
        let nx = ((f64::from(max[0]) - origin[0]) / CELL).ceil().max(1.0) as usize;
        let ny = ((f64::from(max[1]) - origin[1]) / CELL).ceil().max(1.0) as usize;
        let mut free = Vec::with_capacity(nx * ny);
        for iy in 0..ny {
            for ix in 0..nx {
                let x = origin[0] + (ix as f64 + 0.5) * CELL;
                let y = origin[1] + (iy as f64 + 0.5) * CELL;
                free.push(world.static_clearance([x as f32, y as f32]) > ROBOT_RADIUS);
            }
        }
        OccupancyGrid { origin, nx, ny, free }
    }

    fn cell_of(&self, point: [f64; 2]) -> Option<(i64, i64)> {
        let ix = ((point[0] - self.origin[0]) / CELL).floor();
        let iy = ((point[1] - self.origin[1]) / CELL).floor();
        (ix >= 0.0 && iy >= 0.0 && (ix as usize) < self.nx && (iy as usize) < self.ny).then_some((ix as i64, iy as i64))
    }

    fn is_free(&self, (ix, iy): (i64, i64)) -> bool {
        ix >= 0
            && iy >= 0
            && (ix as usize) < self.nx
            && (iy as usize) < self.ny
            && self.free[iy as usize * self.nx + ix as usize]
    }

    fn centre(&self, cell: usize) -> [f64; 2] {
        [
            self.origin[0] + ((cell % self.nx) as f64 + 0.5) * CELL,
            self.origin[1] + ((cell / self.nx) as f64 + 0.5) * CELL,
        ]
    }

    /// True when every point of the segment lies in a free cell (sampled every quarter cell).
    fn line_of_sight(&self, a: [f64; 2], b: [f64; 2]) -> bool {
        let length = (b[0] - a[0]).hypot(b[1] - a[1]);
        let samples = (length / (CELL / 4.0)).ceil().max(1.0) as usize;
        (0..=samples).all(|k| {
            let fraction = k as f64 / samples as f64;
            let point = [a[0] + (b[0] - a[0]) * fraction, a[1] + (b[1] - a[1]) * fraction];
            self.cell_of(point).is_some_and(|cell| self.is_free(cell))
        })
    }

    /// Shortest collision-free path length from `from` to `to`, m.
    pub(crate) fn distance(&self, from: [f32; 2], to: [f32; 2]) -> Option<f32> {
        let from = [f64::from(from[0]), f64::from(from[1])];
        let to = [f64::from(to[0]), f64::from(to[1])];
        let start = self.cell_of(from).filter(|cell| self.is_free(*cell))?;
        let goal = self.cell_of(to).filter(|cell| self.is_free(*cell))?;
        if self.line_of_sight(from, to) {
            return Some(euclid(from, to) as f32);
        }
        let start_index = self.index(start);
        let goal_index = self.index(goal);
        let parent = self.a_star(start_index, goal_index)?;

        // Path from `from` through the cell centres to `to`.
        let mut path = vec![to];
        let mut cell = goal_index;
        while cell != start_index {
            path.push(self.centre(cell));
            cell = parent[cell];
        }
        path.push(self.centre(start_index));
        path.push(from);
        path.reverse();
        Some(self.shortcut_length(&path) as f32)
    }

    /// Index into `free` of an in-grid cell.
    fn index(&self, (ix, iy): (i64, i64)) -> usize {
        iy as usize * self.nx + ix as usize
    }

    /// A* on cell centres from `start_index` to `goal_index`: each cell's parent on a shortest
    /// path, or `None` when the goal cannot be reached.
    fn a_star(&self, start_index: usize, goal_index: usize) -> Option<Vec<usize>> {
        let goal_centre = self.centre(goal_index);
        let mut cost = vec![f64::INFINITY; self.free.len()];
        let mut parent = vec![usize::MAX; self.free.len()];
        let mut open = BinaryHeap::new();
        cost[start_index] = 0.0;
        open.push(Candidate { estimate: euclid(self.centre(start_index), goal_centre), cell: start_index });
        while let Some(Candidate { estimate, cell }) = open.pop() {
            if cell == goal_index {
                break;
            }
            let here = self.centre(cell);
            if estimate > cost[cell] + euclid(here, goal_centre) + 1e-9 {
                continue; // stale entry
            }
            let (cx, cy) = ((cell % self.nx) as i64, (cell / self.nx) as i64);
            for ((dx, dy), swept) in MOVES {
                let next = (cx + dx, cy + dy);
                if !self.is_free(next) || !swept.iter().all(|(sx, sy)| self.is_free((cx + sx, cy + sy))) {
                    continue;
                }
                let next_index = self.index(next);
                let step = CELL * ((dx * dx + dy * dy) as f64).sqrt();
                let next_cost = cost[cell] + step;
                if next_cost < cost[next_index] {
                    cost[next_index] = next_cost;
                    parent[next_index] = cell;
                    open.push(Candidate {
                        estimate: next_cost + euclid(self.centre(next_index), goal_centre),
                        cell: next_index,
                    });
                }
            }
        }
        cost[goal_index].is_finite().then_some(parent)
    }

    /// Length of `path` (at least 2 points) after greedy line-of-sight shortcuts: from each
    /// anchor, straight to the farthest point in a row that is still visible.
    fn shortcut_length(&self, path: &[[f64; 2]]) -> f64 {
        let mut length = 0.0;
        let mut anchor = path[0];
        let mut last_visible = path[1];
        for point in &path[2..] {
            if self.line_of_sight(anchor, *point) {
                last_visible = *point;
            } else {
                length += euclid(anchor, last_visible);
                anchor = last_visible;
                last_visible = *point;
            }
        }
        length += euclid(anchor, last_visible);
        length
    }
}

/// Euclidean distance between two points, m.
pub(crate) fn euclid(a: [f64; 2], b: [f64; 2]) -> f64 {
    (b[0] - a[0]).hypot(b[1] - a[1])
}
