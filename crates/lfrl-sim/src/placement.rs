//! The arena checks that need the built [`World`]: the start clear of every shape and of the
//! collision range, goals outside static shapes and away from the start, a start, goals and grid
//! range inside the walls, and a goal rule that can always draw a next goal.

use crate::arena::{ArenaSpec, GoalRule, bounding_box};
use crate::error::Error;
use crate::goals::GoalSampler;
use crate::robot::{N_BEAMS, ROBOT_RADIUS, RobotPose};
use crate::world::World;
use crate::{COLLISION_RANGE, GOAL_RADIUS};

/// Laser range cap of the start check, m (the TurtleBot3 LDS-01's).
const START_SCAN_RANGE: f32 = 3.5;

impl ArenaSpec {
    /// Checks every value and the geometry: positive sizes, convex polygons, a collision-free
    /// start, goals outside static shapes, a start, goals and grid range inside the walls (their
    /// bounding box less [`ROBOT_RADIUS`]), a goal rule that can always
    /// draw a next goal.
    /// [`ArenaSpec::from_toml_str`] and [`Env::new`](crate::Env::new) call it.
    pub fn validate(&self) -> Result<(), Error> {
        self.validate_values()?;
        self.validate_placement()
    }

    /// Start, goals and goal rule against the built geometry.
    fn validate_placement(&self) -> Result<(), Error> {
        let world = World::new(self);
        let interior = Interior::of(self);
        self.check_start(&world, &interior)?;
        self.check_goal_points(&world, &interior)?;
        self.check_grid_range(&interior)?;
        GoalSampler::new(&self.goals, &world).map_err(|reason| self.invalid("goals.rule".into(), reason))?;
        Ok(())
    }

    /// The start lies inside the walls, the footprint touches nothing and no laser reading is a
    /// collision.
    fn check_start(&self, world: &World, interior: &Interior) -> Result<(), Error> {
        let invalid = |reason: String| self.invalid("start".into(), reason);
        let start = RobotPose::from(self.start);
        if !interior.contains([self.start.x, self.start.y]) {
            return Err(invalid(interior.outside("start", [self.start.x, self.start.y])));
        }
        if world.footprint_collides(&start) {
            return Err(invalid(format!(
                "robot footprint at ({}, {}) overlaps a wall or obstacle",
                self.start.x, self.start.y
            )));
        }
        let mut ranges = [0.0; N_BEAMS];
        world.scan(&start, START_SCAN_RANGE, &mut ranges);
        let min_range = ranges.iter().copied().fold(f32::INFINITY, f32::min);
        if min_range < COLLISION_RANGE {
            return Err(invalid(format!(
                "laser range {min_range} at ({}, {}) is below the collision range {COLLISION_RANGE}",
                self.start.x, self.start.y
            )));
        }
        Ok(())
    }

    /// The initial goal and every listed goal lie outside static shapes, inside the walls and
    /// farther than the goal radius from the start.
    fn check_goal_points(&self, world: &World, interior: &Interior) -> Result<(), Error> {
        let invalid = |field: String, reason: String| self.invalid(field, reason);
        let goal_points: Vec<(String, [f32; 2])> = match &self.goals.rule {
            GoalRule::List { points } => points
                .iter()
                .enumerate()
                .map(|(index, point)| (format!("goals.rule.list.points[{index}]"), *point))
                .collect(),
            GoalRule::Grid(_) => Vec::new(),
        };
        for (field, point) in std::iter::once(("goals.initial".to_string(), self.goals.initial)).chain(goal_points) {
            if world.static_clearance(point) <= 0.0 {
                return Err(invalid(
                    field,
                    format!("goal ({}, {}) lies inside a wall or obstacle", point[0], point[1]),
                ));
            }
            if !interior.contains(point) {
                return Err(invalid(field, interior.outside("goal", point)));
            }
            let dx = point[0] - self.start.x;
            let dy = point[1] - self.start.y;
            if dx.hypot(dy) < GOAL_RADIUS {
                return Err(invalid(
                    field,
                    format!("goal ({}, {}) is within the goal radius {GOAL_RADIUS} of the start", point[0], point[1]),
                ));
            }
        }
        Ok(())
    }

    /// A grid rule's range lies inside the walls.
    fn check_grid_range(&self, interior: &Interior) -> Result<(), Error> {
        let GoalRule::Grid(grid) = &self.goals.rule else { return Ok(()) };
        // The grid spans [min, max] on both axes: its corners are its extreme points.
        for (value, field) in [(grid.min, "min"), (grid.max, "max")] {
            if !interior.contains([value, value]) {
                return Err(self.invalid(
                    format!("goals.rule.grid.{field}"),
                    format!(
                        "grid corner ({value}, {value}) of the range {}..{} lies outside the walls ({})",
                        grid.min,
                        grid.max,
                        interior.describe()
                    ),
                ));
            }
        }
        Ok(())
    }
}

/// Where the robot's reference point may be: the walls' axis-aligned bounding box shrunk by
/// [`ROBOT_RADIUS`] on every side. A start or goal outside it lies outside the walls (or in them).
struct Interior {
    low: [f32; 2],
    high: [f32; 2],
}

impl Interior {
    fn of(spec: &ArenaSpec) -> Interior {
        let [min, max] = bounding_box(&spec.walls);
        Interior {
            low: [min[0] + ROBOT_RADIUS, min[1] + ROBOT_RADIUS],
            high: [max[0] - ROBOT_RADIUS, max[1] - ROBOT_RADIUS],
        }
    }

    fn contains(&self, point: [f32; 2]) -> bool {
        (0..2).all(|axis| point[axis] >= self.low[axis] && point[axis] <= self.high[axis])
    }

    /// The bounds for a message: `x -1.895..1.895, y ...: the walls' bounds less the robot radius`.
    fn describe(&self) -> String {
        format!(
            "x {}..{}, y {}..{}: the walls' bounds less the robot radius {ROBOT_RADIUS}",
            rounded(self.low[0]),
            rounded(self.high[0]),
            rounded(self.low[1]),
            rounded(self.high[1])
        )
    }

    /// `{what} (x, y) lies outside the walls (bounds)`.
    fn outside(&self, what: &str, point: [f32; 2]) -> String {
        format!("{what} ({}, {}) lies outside the walls ({})", point[0], point[1], self.describe())
    }
}

/// `value` rounded to 4 decimals for messages (`-1.8950001` -> `-1.895`).
fn rounded(value: f32) -> f64 {
    (f64::from(value) * 1e4).round() / 1e4
}

#[cfg(test)]
mod tests {
    use super::*;

    /// ASCII picture of every builtin arena at t = 0 and t = 10 s (`cargo test -p lfrl-sim
    /// print_maps -- --ignored --nocapture`): `#` static, `o` moving, `S` start, `g` goals.
    #[test]
    #[ignore]
    fn print_maps() {
        for name in ArenaSpec::builtin_names() {
            let spec = ArenaSpec::builtin(name).unwrap();
            for time in [0.0, 10.0] {
                let mut world = World::new(&spec);
                let static_world = World::new(&spec);
                world.set_time(time);
                let [min, max] = bounding_box(&spec.walls);
                let cell = 0.1;
                let goals: Vec<[f32; 2]> = match &spec.goals.rule {
                    GoalRule::List { points } => points.clone(),
                    GoalRule::Grid(_) => vec![spec.goals.initial],
                };
                println!("{name} t = {time}");
                let mut y = max[1] - cell / 2.0;
                while y > min[1] {
                    let mut line = String::new();
                    let mut x = min[0] + cell / 2.0;
                    while x < max[0] {
                        let near = |p: [f32; 2]| (p[0] - x).abs() <= cell / 2.0 && (p[1] - y).abs() <= cell / 2.0;
                        let c = if near([spec.start.x, spec.start.y]) {
                            'S'
                        } else if goals.iter().any(|g| near(*g)) {
                            'g'
                        } else if static_world.static_clearance([x, y]) <= 0.0 {
                            '#'
                        } else if world.footprint_collides(&RobotPose { x: x as f64, y: y as f64, yaw: 0.0 })
                            && world.static_clearance([x, y]) > 0.2
                        {
                            'o'
                        } else {
                            '.'
                        };
                        line.push(c);
                        line.push(' ');
                        x += cell;
                    }
                    println!("{line}");
                    y -= cell;
                }
            }
        }
    }
}
