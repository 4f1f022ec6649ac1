//! The waypoint mode's global planner ([`SimConfig::waypoints`](crate::SimConfig::waypoints)):
//! what a robot with a floor plan gets from a navigation stack's global planner.
//!
//! A costmap of the static map on a 0.05 m grid: a cell whose centre is within [`BLOCKED`] of a
//! wall or static obstacle is blocked, one within [`INFLATION`] costs up to
//! `1 + INFLATION_COST` times its length (an inflation layer, so that paths keep to the middle of
//! doorways and corridors). When the goal changes, Dijkstra from the goal gives every cell its
//! next cell toward it and its path length. The waypoint of a position is the point
//! [`LOOKAHEAD`] along that path (pure pursuit), or the goal when it is nearer. Moving obstacles
//! are not on the map: the learned policy avoids them.
//!
//! Planning fills buffers allocated once, so [`Env::step`](crate::Env::step) stays free of
//! allocation when it draws a new goal.

use std::collections::BinaryHeap;

use crate::arena::{ArenaSpec, bounding_box};
use crate::geodesic::{CELL, Candidate, MOVES, euclid};
use crate::world::World;

/// A cell whose centre is this close to a static shape is blocked, m: the robot's radius
/// (0.105 m) plus the margin the laser's collision test (0.13 m from the laser, 0.032 m behind
/// the centre) needs.
const BLOCKED: f64 = 0.16;

/// Cells closer than this to a static shape cost more, m.
const INFLATION: f64 = 0.4;

/// Extra cost factor of a cell at [`BLOCKED`] (falling quadratically to 0 at [`INFLATION`]).
const INFLATION_COST: f64 = 10.0;

/// How far along the path the waypoint lies, m.
pub const LOOKAHEAD: f64 = 0.35;

/// Most goals whose plans are kept (a list rule's are all kept).
const MAX_PLANS: usize = 32;

/// Most bytes the kept plans take (8 a cell each): room for 528 plans of the office (6.3 x 6.3 m,
/// 15,876 cells), 2 of a 100 x 100 m arena.
const PLAN_BYTES: usize = 64 << 20;

/// Most entries the Dijkstra heap reserves (16 bytes each): every push a map of up to 262,144
/// cells (25 x 25 m) can make.
const HEAP_ENTRIES: usize = 1 << 22;

/// No next cell: blocked, or not connected to the goal.
const NONE: u32 = u32::MAX;

/// The next cell of the goal's own cell: the goal point itself.
const AT_GOAL: u32 = u32::MAX - 1;

/// How far around a blocked cell the planner looks for a planned one, cells.
const SEARCH_RADIUS: i64 = 4;

/// The plan toward one goal: each cell's next cell ([`NONE`], [`AT_GOAL`]) and path length from
/// its centre to the goal, m.
struct Plan {
    goal: Option<[f32; 2]>,
    toward: Vec<u32>,
    length: Vec<f32>,
}

/// The costmap and the plans toward the goals of late.
pub(crate) struct Planner {
    origin: [f64; 2],
    nx: usize,
    ny: usize,
    /// Cost factor of entering each cell (at least 1), infinite when blocked.
    factor: Vec<f64>,
    /// Plans kept, one per goal: a list rule's goals are each planned once.
    plans: Vec<Plan>,
    /// How many of `plans` hold a goal.
    used: usize,
    /// The plan a new goal replaces once all are used (round robin).
    next_slot: usize,
    /// The plan of the current goal.
    current: usize,
    /// Dijkstra's cost of each cell's path to the goal (infinite: none).
    cost: Vec<f64>,
    heap: BinaryHeap<Candidate>,
}

impl Planner {
    /// The costmap of `arena`'s static shapes over the walls' bounding box, with room for the
    /// plans of `goals` goals (at least 1, at most `MAX_PLANS` and as many as `PLAN_BYTES`
    /// hold).
    pub(crate) fn new(world: &World, arena: &ArenaSpec, goals: usize) -> Planner {
        let [min, max] = bounding_box(&arena.walls);
        let origin = [f64::from(min[0]), f64::from(min[1])];
        let nx = ((f64::from(max[0]) - origin[0]) / CELL).ceil().max(1.0) as usize;
        let ny = ((f64::from(max[1]) - origin[1]) / CELL).ceil().max(1.0) as usize;
        let cells = nx * ny;
        let mut factor = Vec::with_capacity(cells);
        for iy in 0..ny {
            for ix in 0..nx {
                let x = origin[0] + (ix as f64 + 0.5) * CELL;
                let y = origin[1] + (iy as f64 + 0.5) * CELL;
                let clearance = f64::from(world.static_clearance([x as f32, y as f32]));
                factor.push(if clearance <= BLOCKED {
                    f64::INFINITY
                } else if clearance < INFLATION {
                    let depth = (INFLATION - clearance) / (INFLATION - BLOCKED);
                    1.0 + INFLATION_COST * depth * depth
                } else {
                    1.0
                });
            }
        }
        let kept = goals.min(MAX_PLANS).min(PLAN_BYTES / (cells * 8).max(1)).max(1);
        let plans = (0..kept)
            .map(|_| Plan { goal: None, toward: vec![NONE; cells], length: vec![f32::INFINITY; cells] })
            .collect();
        Planner {
            origin,
            nx,
            ny,
            factor,
            plans,
            used: 0,
            next_slot: 0,
            current: 0,
            cost: vec![f64::INFINITY; cells],
            // Every relaxation pushes at most once per move: this bound keeps planning free of
            // allocation (up to HEAP_ENTRIES; a larger map's heap grows in its first plans).
            heap: BinaryHeap::with_capacity((cells * MOVES.len() + 1).min(HEAP_ENTRIES)),
        }
    }

    fn cell_of(&self, point: [f64; 2]) -> Option<(i64, i64)> {
        cell_of(self.origin, self.nx, self.ny, point)
    }

    fn index(&self, (ix, iy): (i64, i64)) -> Option<usize> {
        (ix >= 0 && iy >= 0 && (ix as usize) < self.nx && (iy as usize) < self.ny)
            .then(|| iy as usize * self.nx + ix as usize)
    }

    fn centre(&self, cell: usize) -> [f64; 2] {
        [
            self.origin[0] + ((cell % self.nx) as f64 + 0.5) * CELL,
            self.origin[1] + ((cell / self.nx) as f64 + 0.5) * CELL,
        ]
    }

    /// Makes the plan toward `goal` the current one, planning it unless it is kept.
    pub(crate) fn plan(&mut self, goal: [f32; 2]) {
        if self.plans[self.current].goal == Some(goal) {
            return;
        }
        if let Some(kept) = self.plans[..self.used].iter().position(|plan| plan.goal == Some(goal)) {
            self.current = kept;
            return;
        }
        let slot = if self.used < self.plans.len() {
            self.used += 1;
            self.used - 1
        } else {
            let slot = self.next_slot;
            self.next_slot = (slot + 1) % self.plans.len();
            slot
        };
        self.current = slot;
        self.dijkstra(slot, goal);
    }

    /// Dijkstra from `goal` over the costmap into `plans[slot]`.
    fn dijkstra(&mut self, slot: usize, goal: [f32; 2]) {
        let plan = &mut self.plans[slot];
        plan.goal = Some(goal);
        plan.toward.fill(NONE);
        plan.length.fill(f32::INFINITY);
        self.cost.fill(f64::INFINITY);
        self.heap.clear();
        let goal = [f64::from(goal[0]), f64::from(goal[1])];
        let (origin, nx, ny) = (self.origin, self.nx, self.ny);
        let index = |(ix, iy): (i64, i64)| {
            (ix >= 0 && iy >= 0 && (ix as usize) < nx && (iy as usize) < ny).then(|| iy as usize * nx + ix as usize)
        };
        let centre = |cell: usize| {
            [origin[0] + ((cell % nx) as f64 + 0.5) * CELL, origin[1] + ((cell / nx) as f64 + 0.5) * CELL]
        };
        let Some(goal_cell) = cell_of(origin, nx, ny, goal).and_then(index) else { return };
        self.cost[goal_cell] = 0.0;
        plan.toward[goal_cell] = AT_GOAL;
        plan.length[goal_cell] = euclid(centre(goal_cell), goal) as f32;
        self.heap.push(Candidate { estimate: 0.0, cell: goal_cell });
        let factor = &self.factor;
        while let Some(Candidate { estimate: cost, cell }) = self.heap.pop() {
            if cost > self.cost[cell] {
                continue; // stale entry
            }
            let (cx, cy) = ((cell % nx) as i64, (cell / nx) as i64);
            for ((dx, dy), swept) in MOVES {
                let Some(next) = index((cx + dx, cy + dy)) else { continue };
                let clear =
                    |offset: &(i64, i64)| index((cx + offset.0, cy + offset.1)).is_some_and(|c| factor[c].is_finite());
                if !factor[next].is_finite() || !swept.iter().all(clear) {
                    continue;
                }
                let step = CELL * ((dx * dx + dy * dy) as f64).sqrt();
                let next_cost = cost + step * factor[next];
                if next_cost < self.cost[next] {
                    self.cost[next] = next_cost;
                    plan.toward[next] = cell as u32;
                    plan.length[next] = plan.length[cell] + step as f32;
                    self.heap.push(Candidate { estimate: next_cost, cell: next });
                }
            }
        }
    }

    /// The planned cell nearest `point`: its own, or the nearest planned one within
    /// [`SEARCH_RADIUS`] cells (the robot may stand closer to a wall than [`BLOCKED`]).
    fn planned_cell(&self, point: [f64; 2]) -> Option<usize> {
        let (ix, iy) = self.cell_of(point)?;
        let toward = &self.plans[self.current].toward;
        if let Some(cell) = self.index((ix, iy)).filter(|&c| toward[c] != NONE) {
            return Some(cell);
        }
        let mut best: Option<(f64, usize)> = None;
        for dy in -SEARCH_RADIUS..=SEARCH_RADIUS {
            for dx in -SEARCH_RADIUS..=SEARCH_RADIUS {
                let Some(cell) = self.index((ix + dx, iy + dy)) else { continue };
                if toward[cell] == NONE {
                    continue;
                }
                let distance = euclid(point, self.centre(cell));
                if best.is_none_or(|(d, c)| distance < d || (distance == d && cell < c)) {
                    best = Some((distance, cell));
                }
            }
        }
        best.map(|(_, cell)| cell)
    }

    /// The waypoint of a robot at `point` and its path length to the goal (through the
    /// waypoint), m, under the last [`Planner::plan`]. The goal and the straight distance when
    /// no path is known (the robot or the goal off the map).
    pub(crate) fn waypoint(&self, point: [f64; 2]) -> ([f64; 2], f64) {
        let plan = &self.plans[self.current];
        let Some(goal) = plan.goal.map(|g| [f64::from(g[0]), f64::from(g[1])]) else { return (point, 0.0) };
        let Some(mut cell) = self.planned_cell(point) else { return (goal, euclid(point, goal)) };
        let mut travelled = 0.0;
        let mut previous = point;
        loop {
            let next = plan.toward[cell];
            let (target, remaining) = if next == AT_GOAL {
                (goal, 0.0)
            } else {
                let next = next as usize;
                cell = next;
                (self.centre(next), f64::from(plan.length[next]))
            };
            travelled += euclid(previous, target);
            if travelled >= LOOKAHEAD || next == AT_GOAL {
                return (target, euclid(point, target) + remaining);
            }
            previous = target;
        }
    }
}

/// The cell of `point` in a grid of `nx` x `ny` cells from `origin`.
fn cell_of(origin: [f64; 2], nx: usize, ny: usize, point: [f64; 2]) -> Option<(i64, i64)> {
    let ix = ((point[0] - origin[0]) / CELL).floor();
    let iy = ((point[1] - origin[1]) / CELL).floor();
    (ix >= 0.0 && iy >= 0.0 && (ix as usize) < nx && (iy as usize) < ny).then_some((ix as i64, iy as i64))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn office() -> (World, ArenaSpec) {
        let arena = ArenaSpec::builtin("office").unwrap();
        (World::new(&arena), arena)
    }

    #[test]
    fn the_waypoint_leads_out_of_a_room_through_its_door() {
        let (world, arena) = office();
        let mut planner = Planner::new(&world, &arena, 2);
        // From the north-west room to the south-west room: through the north-west door
        // (x -1.4..-0.6 at y 0.65), never straight south through the corridor wall.
        planner.plan([-2.5, -2.5]);
        let (waypoint, length) = planner.waypoint([-2.5, 2.5]);
        let straight = 5.0;
        assert!(length > straight + 1.0, "the path goes round by the doors: {length}");
        assert!(
            euclid(waypoint, [-2.5, 2.5]) >= LOOKAHEAD - 1e-9
                && euclid(waypoint, [-2.5, 2.5]) <= LOOKAHEAD + CELL * 2.3
        );
        // Walk the waypoints: the robot passes the north-west door and reaches the goal.
        let mut position = [-2.5, 2.5];
        let mut through_door = false;
        for _ in 0..200 {
            let (waypoint, _) = planner.waypoint(position);
            let step = euclid(position, waypoint).min(0.1);
            let heading = (waypoint[1] - position[1]).atan2(waypoint[0] - position[0]);
            position = [position[0] + step * heading.cos(), position[1] + step * heading.sin()];
            assert!(world.static_clearance([position[0] as f32, position[1] as f32]) > 0.13, "{position:?}");
            through_door |= (position[1] - 0.65).abs() < 0.05 && (-1.4..-0.6).contains(&position[0]);
            if euclid(position, [-2.5, -2.5]) < 0.05 {
                break;
            }
        }
        assert!(through_door);
        assert!(euclid(position, [-2.5, -2.5]) < 0.05, "reached {position:?}");
    }

    #[test]
    fn every_builtin_goal_has_a_plan_from_the_start() {
        // The costmap blocks more than the SPL grid (0.16 m against the robot's 0.105 m): every
        // goal must still be reachable through it, or the waypoint mode falls back to the goal.
        for name in ArenaSpec::builtin_names() {
            let arena = ArenaSpec::builtin(name).unwrap();
            let world = World::new(&arena);
            let goals = crate::goals::GoalSampler::new(&arena.goals, &world).unwrap().candidates();
            let mut planner = Planner::new(&world, &arena, 1);
            let start = [f64::from(arena.start.x), f64::from(arena.start.y)];
            for goal in goals.into_iter().chain([arena.goals.initial]) {
                planner.plan(goal);
                let cell = planner.planned_cell(start);
                assert!(cell.is_some(), "{name}: no path from the start to {goal:?}");
                let (_, length) = planner.waypoint(start);
                let straight = euclid(start, [f64::from(goal[0]), f64::from(goal[1])]);
                assert!(length.is_finite() && length >= straight - 0.05, "{name}: {goal:?} {length} < {straight}");
            }
        }
    }

    #[test]
    fn in_sight_and_near_the_waypoint_is_the_goal() {
        let (world, arena) = office();
        let mut planner = Planner::new(&world, &arena, 2);
        planner.plan([0.5, 0.0]);
        let (waypoint, length) = planner.waypoint([0.2, 0.0]);
        assert_eq!(waypoint, [f64::from(0.5f32), 0.0]);
        assert!((length - 0.3).abs() < 1e-6, "{length}");
    }

    #[test]
    fn kept_plans_and_replanned_ones_agree_and_allocate_nothing() {
        let (world, arena) = office();
        let mut planner = Planner::new(&world, &arena, 2);
        let capacity = planner.heap.capacity();
        let goals = [[2.5, 2.5], [-2.5, -2.5], [0.5, 0.0]];
        let mut first = Vec::new();
        for goal in goals {
            planner.plan(goal);
            first.push(planner.waypoint([-2.6, 0.0]));
        }
        // Two slots for three goals: [2.5, 2.5] was replaced and is planned again.
        for (goal, expected) in goals.into_iter().zip(first).rev() {
            planner.plan(goal);
            assert_eq!(planner.waypoint([-2.6, 0.0]), expected, "{goal:?}");
            assert_eq!(planner.heap.capacity(), capacity);
        }
    }
}
