//! Arenas as data: walls, obstacles, moving obstacles, goal rule, start, rewards, limits, and
//! the checks of them that need no world (value ranges, shapes, motions, goal rules); the
//! `placement` module checks the rest against the built world.
//!
//! An arena is a TOML file (see `arenas/*.toml` at the repository root). Every coordinate is in
//! metres in the world frame, every angle in radians (counter-clockwise positive, 0 = +x).

use serde::{Deserialize, Serialize};

use crate::GOAL_RADIUS;
use crate::error::Error;
use crate::robot::{Pose, wrap_angle};

/// A 2D shape placed in the world. In TOML a shape is a one-key table naming its kind, e.g.
/// `{ circle = { centre = [0.6, 0.6], radius = 0.15 } }`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case", deny_unknown_fields)]
pub enum Shape {
    /// A disc (cylinder seen from above).
    Circle {
        /// Centre, m.
        #[serde(deserialize_with = "pair")]
        centre: [f32; 2],
        /// Radius, m (> 0).
        radius: f32,
    },
    /// A rectangle.
    Box {
        /// Centre, m.
        #[serde(deserialize_with = "pair")]
        centre: [f32; 2],
        /// Full side lengths along its own x and y axes, m (> 0).
        #[serde(deserialize_with = "pair")]
        size: [f32; 2],
        /// Rotation about the centre, rad (default 0).
        #[serde(default, skip_serializing_if = "is_zero")]
        angle: f32,
    },
    /// A convex polygon given by its vertices (every point must be a hull vertex).
    Polygon {
        /// Vertices, m, in either winding order.
        #[serde(deserialize_with = "pairs")]
        points: Vec<[f32; 2]>,
    },
    /// A straight wall piece from `from` to `to` (no end caps): a box of that length.
    Segment {
        /// First end of the centre line, m.
        #[serde(deserialize_with = "pair")]
        from: [f32; 2],
        /// Second end of the centre line, m.
        #[serde(deserialize_with = "pair")]
        to: [f32; 2],
        /// Full thickness, m (> 0).
        thickness: f32,
    },
}

impl Shape {
    /// This shape (as the arena gives it at t = 0) with its centre moved to `centre` and turned by
    /// `turn` rad about it (a rotating group turns its shapes with it).
    pub fn moved(&self, centre: [f32; 2], turn: f32) -> Shape {
        match self {
            Shape::Circle { radius, .. } => Shape::Circle { centre, radius: *radius },
            Shape::Box { size, angle, .. } => Shape::Box { centre, size: *size, angle: angle + turn },
            Shape::Segment { from, to, thickness } => {
                let half = [(to[0] - from[0]) / 2.0, (to[1] - from[1]) / 2.0];
                let (sin, cos) = turn.sin_cos();
                let half = [half[0] * cos - half[1] * sin, half[0] * sin + half[1] * cos];
                Shape::Segment {
                    from: [centre[0] - half[0], centre[1] - half[1]],
                    to: [centre[0] + half[0], centre[1] + half[1]],
                    thickness: *thickness,
                }
            }
            Shape::Polygon { points } => {
                let n = points.len().max(1) as f32;
                let mean = points.iter().fold([0.0f32; 2], |acc, p| [acc[0] + p[0] / n, acc[1] + p[1] / n]);
                let (sin, cos) = turn.sin_cos();
                let points = points
                    .iter()
                    .map(|p| {
                        let d = [p[0] - mean[0], p[1] - mean[1]];
                        [centre[0] + d[0] * cos - d[1] * sin, centre[1] + d[0] * sin + d[1] * cos]
                    })
                    .collect();
                Shape::Polygon { points }
            }
        }
    }
}

/// `[x, y]`, refusing arrays of any other length (serde's `[f32; 2]` drops extra values).
fn pair<'de, D: serde::Deserializer<'de>>(deserializer: D) -> Result<[f32; 2], D::Error> {
    let values = Vec::<f32>::deserialize(deserializer)?;
    <[f32; 2]>::try_from(values.as_slice())
        .map_err(|_| serde::de::Error::invalid_length(values.len(), &"an array of length 2, [x, y]"))
}

/// A list of `[x, y]` points, each checked as [`pair`] checks one.
fn pairs<'de, D: serde::Deserializer<'de>>(deserializer: D) -> Result<Vec<[f32; 2]>, D::Error> {
    #[derive(Deserialize)]
    struct Point(#[serde(deserialize_with = "pair")] [f32; 2]);
    Ok(Vec::<Point>::deserialize(deserializer)?.into_iter().map(|Point(point)| point).collect())
}

fn is_zero(value: &f32) -> bool {
    *value == 0.0
}

/// How a moving obstacle moves. Positions are pure functions of simulated time `t`, with the
/// shapes exactly where the file puts them at `t = 0`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case", deny_unknown_fields)]
pub enum Motion {
    /// Rigid rotation of all the group's shapes about `pivot` by the angle `rate * t`.
    Rotation {
        /// Centre of rotation, m.
        #[serde(deserialize_with = "pair")]
        pivot: [f32; 2],
        /// Angular rate, rad/s, counter-clockwise positive.
        rate: f32,
    },
    /// Translation along a closed polyline at constant speed (the loop closes from the last
    /// waypoint back to the first). At `t = 0` the group's reference point is `offset` metres
    /// along the loop from `waypoints[0]`; the shapes keep their orientation.
    WaypointLoop {
        /// Loop corners, m (at least 2).
        #[serde(deserialize_with = "pairs")]
        waypoints: Vec<[f32; 2]>,
        /// Speed along the loop, m/s (>= 0).
        speed: f32,
        /// Arc length along the loop at `t = 0`, m (default 0).
        #[serde(default, skip_serializing_if = "is_zero")]
        offset: f32,
    },
}

/// A group of shapes moving together.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MovingObstacle {
    /// The motion shared by all shapes of the group.
    pub motion: Motion,
    /// The shapes at `t = 0` (world frame).
    pub shapes: Vec<Shape>,
}

/// Terminal and shaping reward values (ML-2018 `setReward`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Rewards {
    /// Reward on reaching the goal (replaces the shaping reward).
    pub goal: f32,
    /// Reward on collision (replaces the shaping reward).
    pub collision: f32,
    /// Optional stage-4 style penalty added to the shaping reward near obstacles.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub proximity: Option<ProximityPenalty>,
}

/// `value` is added to the step reward when the rounded minimum laser range is below `distance`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ProximityPenalty {
    /// Added reward (stage 4: -5).
    pub value: f32,
    /// Minimum laser range below which it applies, m (stage 4: 0.5).
    pub distance: f32,
}

/// Where goals appear.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GoalSpec {
    /// The first goal after a seeded reset ((0.6, 0) in every ROBOTIS stage), m.
    #[serde(deserialize_with = "pair")]
    pub initial: [f32; 2],
    /// How the next goal is drawn once one is reached.
    pub rule: GoalRule,
}

/// Goal respawn rule (ML-2018 `respawnGoal.py`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case", deny_unknown_fields)]
pub enum GoalRule {
    /// Stages 1-3: uniform draws on a square grid with rejection.
    Grid(GridGoalRule),
    /// Stage 4: a uniform index into a fixed list, redrawn while equal to the previous index
    /// (which starts at 0, the index of the initial goal).
    List {
        /// Goal points, m (at least 2).
        #[serde(deserialize_with = "pairs")]
        points: Vec<[f32; 2]>,
    },
}

/// Uniform draws of `(x, y)` from the grid `{min, min + spacing, ..., max}²`, rejected while
/// inside any exclusion box (`|x - cx| <= exclusion_half_size && |y - cy| <= exclusion_half_size`),
/// while `|x - last_x| < min_separation && |y - last_y| < min_separation` for the previous goal,
/// or while closer than `min_clearance` to a static shape. Stages 1-3: `[-1.2, 1.2]`, 0.1, the
/// four cylinder centres and (0, 0), 0.4, 1.0, 0.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GridGoalRule {
    /// Smallest coordinate, m.
    pub min: f32,
    /// Largest coordinate, m.
    pub max: f32,
    /// Grid spacing, m (> 0).
    pub spacing: f32,
    /// Centres of the square exclusion zones, m.
    #[serde(deserialize_with = "pairs", default)]
    pub exclusion_centres: Vec<[f32; 2]>,
    /// Half side of every exclusion square, m (boundary excluded too).
    pub exclusion_half_size: f32,
    /// Per-axis distance to the previous goal below which a draw is rejected, m.
    pub min_separation: f32,
    /// Draws closer than this to a wall or static obstacle are rejected, m (default 0).
    #[serde(default, skip_serializing_if = "is_zero")]
    pub min_clearance: f32,
}

/// A complete arena: geometry, motion, goals, start, rewards and episode limits.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ArenaSpec {
    /// Short identifier, e.g. `env2`.
    pub name: String,
    /// One paragraph for humans: origin, layout, reward style.
    pub description: String,
    /// Steps after which an episode is truncated (ROBOTIS: 500), unless
    /// [`SimConfig::step_limit`](crate::SimConfig::step_limit) overrides it.
    pub step_limit: u32,
    /// Score an agent must reach to count as trained here; absent until measured.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub score_requirement: Option<f32>,
    /// Robot pose at every reset.
    pub start: Pose,
    /// Reward values.
    pub rewards: Rewards,
    /// Goal placement.
    pub goals: GoalSpec,
    /// Static boundary shapes; their bounding box defines [`ArenaSpec::scale`].
    pub walls: Vec<Shape>,
    /// Static obstacles inside the walls.
    #[serde(default)]
    pub obstacles: Vec<Shape>,
    /// Moving obstacle groups.
    #[serde(default)]
    pub moving: Vec<MovingObstacle>,
}

/// The most values per axis of a grid goal rule (a million points in all).
pub const MAX_GRID_VALUES: usize = 1000;
/// The largest side of the walls' bounding box, m (the SPL map is a 0.05 m grid over it).
pub const MAX_ARENA_SIDE: f32 = 100.0;

impl ArenaSpec {
    /// The arena as TOML; [`ArenaSpec::from_toml_str`] gives back an equal spec.
    pub fn to_toml_string(&self) -> String {
        toml::to_string(self).expect("an ArenaSpec always serializes to TOML")
    }

    /// Side length, m, of the square bounding the walls' bounding box (4.0 for stages 1-3,
    /// 5.0 for stage 4).
    pub fn scale(&self) -> f32 {
        let [min, max] = bounding_box(&self.walls);
        (max[0] - min[0]).max(max[1] - min[1])
    }

    /// An [`Error::InvalidArena`] for this arena.
    pub(crate) fn invalid(&self, field: String, reason: String) -> Error {
        Error::InvalidArena { arena: self.name.clone(), field, reason }
    }

    /// The checks that need no world, in the order their errors are reported: ranges of the
    /// individual values, shapes, motions, the goal rule, and the walls' extent.
    pub(crate) fn validate_values(&self) -> Result<(), Error> {
        self.check_scalars()?;
        self.check_shapes()?;
        check_point(self.goals.initial).map_err(|reason| self.invalid("goals.initial".into(), reason))?;
        match &self.goals.rule {
            GoalRule::Grid(grid) => self.check_grid_rule(grid)?,
            GoalRule::List { points } => self.check_list_rule(points)?,
        }
        self.check_walls_span()
    }

    /// Name, step limit, score requirement, start pose and rewards.
    fn check_scalars(&self) -> Result<(), Error> {
        let invalid = |field: String, reason: String| self.invalid(field, reason);
        if self.name.trim().is_empty() {
            return Err(invalid("name".into(), "must not be empty".into()));
        }
        if self.step_limit == 0 {
            return Err(invalid("step_limit".into(), "must be at least 1".into()));
        }
        if let Some(score) = self.score_requirement {
            check_finite(score).map_err(|reason| invalid("score_requirement".into(), reason))?;
        }
        for (value, field) in [(self.start.x, "start.x"), (self.start.y, "start.y"), (self.start.yaw, "start.yaw")] {
            check_finite(value).map_err(|reason| invalid(field.into(), reason))?;
        }
        check_finite(self.rewards.goal).map_err(|reason| invalid("rewards.goal".into(), reason))?;
        check_finite(self.rewards.collision).map_err(|reason| invalid("rewards.collision".into(), reason))?;
        if let Some(proximity) = &self.rewards.proximity {
            check_finite(proximity.value).map_err(|reason| invalid("rewards.proximity.value".into(), reason))?;
            check_positive(proximity.distance)
                .map_err(|reason| invalid("rewards.proximity.distance".into(), reason))?;
        }
        Ok(())
    }

    /// Walls, static obstacles and moving groups (their motions and shapes).
    fn check_shapes(&self) -> Result<(), Error> {
        let invalid = |field: String, reason: String| self.invalid(field, reason);
        if self.walls.is_empty() {
            return Err(invalid("walls".into(), "must contain at least one shape".into()));
        }
        for (index, shape) in self.walls.iter().enumerate() {
            check_shape(shape).map_err(|(field, reason)| invalid(format!("walls[{index}].{field}"), reason))?;
        }
        for (index, shape) in self.obstacles.iter().enumerate() {
            check_shape(shape).map_err(|(field, reason)| invalid(format!("obstacles[{index}].{field}"), reason))?;
        }
        for (index, moving) in self.moving.iter().enumerate() {
            check_motion(&moving.motion)
                .map_err(|(field, reason)| invalid(format!("moving[{index}].motion.{field}"), reason))?;
            if moving.shapes.is_empty() {
                return Err(invalid(format!("moving[{index}].shapes"), "must contain at least one shape".into()));
            }
            for (shape_index, shape) in moving.shapes.iter().enumerate() {
                check_shape(shape).map_err(|(field, reason)| {
                    invalid(format!("moving[{index}].shapes[{shape_index}].{field}"), reason)
                })?;
            }
        }
        Ok(())
    }

    /// A grid rule's values: a finite, ordered range of at most [`MAX_GRID_VALUES`] per axis, a
    /// separation of at least the goal radius, non-negative sizes, finite exclusion centres.
    fn check_grid_rule(&self, grid: &GridGoalRule) -> Result<(), Error> {
        let invalid = |field: String, reason: String| self.invalid(field, reason);
        for (value, field) in [(grid.min, "min"), (grid.max, "max")] {
            check_finite(value).map_err(|reason| invalid(format!("goals.rule.grid.{field}"), reason))?;
        }
        check_positive(grid.spacing).map_err(|reason| invalid("goals.rule.grid.spacing".into(), reason))?;
        if grid.min > grid.max {
            return Err(invalid(
                "goals.rule.grid.max".into(),
                format!("must be >= min = {}, got {}", grid.min, grid.max),
            ));
        }
        // The grid is compiled point by point (n² of them) when the arena loads.
        let per_axis = (grid.max - grid.min) / grid.spacing + 1.0;
        if per_axis > MAX_GRID_VALUES as f32 {
            return Err(invalid(
                "goals.rule.grid.spacing".into(),
                format!(
                    "gives {} grid values per axis ({} points); the most is {MAX_GRID_VALUES} per axis, got spacing {}",
                    per_axis.floor(),
                    (per_axis.floor() as f64).powi(2),
                    grid.spacing
                ),
            ));
        }
        if grid.min_separation < GOAL_RADIUS {
            return Err(invalid(
                "goals.rule.grid.min_separation".into(),
                format!(
                    "must be at least the goal radius {GOAL_RADIUS} (else the next goal can be the one just reached), got {}",
                    grid.min_separation
                ),
            ));
        }
        for (value, field) in [
            (grid.exclusion_half_size, "exclusion_half_size"),
            (grid.min_separation, "min_separation"),
            (grid.min_clearance, "min_clearance"),
        ] {
            check_non_negative(value).map_err(|reason| invalid(format!("goals.rule.grid.{field}"), reason))?;
        }
        for (index, centre) in grid.exclusion_centres.iter().enumerate() {
            check_point(*centre)
                .map_err(|reason| invalid(format!("goals.rule.grid.exclusion_centres[{index}]"), reason))?;
        }
        Ok(())
    }

    /// A list rule's points: at least two, finite, pairwise farther apart than the goal radius,
    /// and the initial goal not one of the points that can be drawn next.
    fn check_list_rule(&self, points: &[[f32; 2]]) -> Result<(), Error> {
        let invalid = |field: String, reason: String| self.invalid(field, reason);
        if points.len() < 2 {
            return Err(invalid(
                "goals.rule.list.points".into(),
                format!("needs at least 2 points (the next goal must differ), got {}", points.len()),
            ));
        }
        for (index, point) in points.iter().enumerate() {
            check_point(*point).map_err(|reason| invalid(format!("goals.rule.list.points[{index}]"), reason))?;
        }
        // Reaching a goal must not reach the next one at once (a reward on every step).
        let apart = |a: [f32; 2], b: [f32; 2]| (a[0] - b[0]).hypot(a[1] - b[1]);
        for j in 1..points.len() {
            if let Some(i) = (0..j).find(|&i| apart(points[i], points[j]) < GOAL_RADIUS) {
                return Err(invalid(
                    format!("goals.rule.list.points[{j}]"),
                    format!(
                        "({}, {}) is closer than the goal radius {GOAL_RADIUS} to points[{i}] ({}, {}): reaching one reaches the other",
                        points[j][0], points[j][1], points[i][0], points[i][1]
                    ),
                ));
            }
            // The rule starts as if at points[0] and never redraws the current index.
            if apart(self.goals.initial, points[j]) < GOAL_RADIUS {
                return Err(invalid(
                    "goals.initial".into(),
                    format!(
                        "({}, {}) is points[{j}] of the list, which can be drawn next; list it first (the rule starts at points[0])",
                        self.goals.initial[0], self.goals.initial[1]
                    ),
                ));
            }
        }
        Ok(())
    }

    /// The walls span at most [`MAX_ARENA_SIDE`] along either axis (the SPL grid covers them).
    fn check_walls_span(&self) -> Result<(), Error> {
        let [low, high] = bounding_box(&self.walls);
        if let Some(axis) = (0..2).find(|&axis| high[axis] - low[axis] > MAX_ARENA_SIDE) {
            return Err(self.invalid(
                "walls".into(),
                format!("span {} m along {}; the most is {MAX_ARENA_SIDE} m", high[axis] - low[axis], ["x", "y"][axis]),
            ));
        }
        Ok(())
    }
}

/// A value for a message; an infinity is most often a number beyond f32's range in the file.
fn non_finite(value: f32) -> String {
    if value.is_infinite() { format!("{value} (numbers beyond ±3.4e38 read as infinite)") } else { value.to_string() }
}

fn check_finite(value: f32) -> Result<(), String> {
    if value.is_finite() { Ok(()) } else { Err(format!("must be finite, got {}", non_finite(value))) }
}

fn check_positive(value: f32) -> Result<(), String> {
    if value.is_finite() && value > 0.0 { Ok(()) } else { Err(format!("must be positive, got {}", non_finite(value))) }
}

fn check_non_negative(value: f32) -> Result<(), String> {
    if value.is_finite() && value >= 0.0 { Ok(()) } else { Err(format!("must be >= 0, got {}", non_finite(value))) }
}

fn check_point(point: [f32; 2]) -> Result<(), String> {
    if point.iter().all(|value| value.is_finite()) {
        Ok(())
    } else {
        Err(format!("must be finite, got [{}, {}]", non_finite(point[0]), non_finite(point[1])))
    }
}

/// Checks one shape; on error returns (field path below the shape, reason).
fn check_shape(shape: &Shape) -> Result<(), (String, String)> {
    match shape {
        Shape::Circle { centre, radius } => {
            check_point(*centre).map_err(|reason| ("circle.centre".into(), reason))?;
            check_positive(*radius).map_err(|reason| ("circle.radius".into(), reason))
        }
        Shape::Box { centre, size, angle } => {
            check_point(*centre).map_err(|reason| ("box.centre".into(), reason))?;
            if !(size.iter().all(|side| side.is_finite() && *side > 0.0)) {
                return Err(("box.size".into(), format!("sides must be positive, got [{}, {}]", size[0], size[1])));
            }
            check_finite(*angle).map_err(|reason| ("box.angle".into(), reason))
        }
        Shape::Polygon { points } => {
            for (index, point) in points.iter().enumerate() {
                check_point(*point).map_err(|reason| (format!("polygon.points[{index}]"), reason))?;
            }
            if points.len() < 3 {
                return Err(("polygon.points".into(), format!("needs at least 3 points, got {}", points.len())));
            }
            if !is_strictly_convex(points) {
                return Err((
                    "polygon.points".into(),
                    "must be the vertices of a convex polygon in order (no repeated, collinear or reflex vertex)"
                        .into(),
                ));
            }
            Ok(())
        }
        Shape::Segment { from, to, thickness } => {
            check_point(*from).map_err(|reason| ("segment.from".into(), reason))?;
            check_point(*to).map_err(|reason| ("segment.to".into(), reason))?;
            check_positive(*thickness).map_err(|reason| ("segment.thickness".into(), reason))?;
            if from == to {
                return Err(("segment.to".into(), format!("must differ from `from` = [{}, {}]", from[0], from[1])));
            }
            Ok(())
        }
    }
}

/// True when consecutive edges always turn the same way (either winding).
fn is_strictly_convex(points: &[[f32; 2]]) -> bool {
    let n = points.len();
    let mut sign = 0.0f64;
    for i in 0..n {
        let a = points[i];
        let b = points[(i + 1) % n];
        let c = points[(i + 2) % n];
        let cross = (f64::from(b[0]) - f64::from(a[0])) * (f64::from(c[1]) - f64::from(b[1]))
            - (f64::from(b[1]) - f64::from(a[1])) * (f64::from(c[0]) - f64::from(b[0]));
        if cross.abs() < 1e-9 {
            return false;
        }
        if sign == 0.0 {
            sign = cross.signum();
        } else if cross.signum() != sign {
            return false;
        }
    }
    // Same turn direction everywhere also holds for star polygons; the angles must sum to 2π.
    let mut total_turn = 0.0f64;
    for i in 0..n {
        let a = points[i];
        let b = points[(i + 1) % n];
        let c = points[(i + 2) % n];
        let heading_1 = (f64::from(b[1]) - f64::from(a[1])).atan2(f64::from(b[0]) - f64::from(a[0]));
        let heading_2 = (f64::from(c[1]) - f64::from(b[1])).atan2(f64::from(c[0]) - f64::from(b[0]));
        total_turn += wrap_angle(heading_2 - heading_1);
    }
    (total_turn.abs() - std::f64::consts::TAU).abs() < 1e-6
}

fn check_motion(motion: &Motion) -> Result<(), (String, String)> {
    match motion {
        Motion::Rotation { pivot, rate } => {
            check_point(*pivot).map_err(|reason| ("rotation.pivot".into(), reason))?;
            check_finite(*rate).map_err(|reason| ("rotation.rate".into(), reason))
        }
        Motion::WaypointLoop { waypoints, speed, offset } => {
            if waypoints.len() < 2 {
                return Err((
                    "waypoint_loop.waypoints".into(),
                    format!("needs at least 2 waypoints, got {}", waypoints.len()),
                ));
            }
            for (index, point) in waypoints.iter().enumerate() {
                check_point(*point).map_err(|reason| (format!("waypoint_loop.waypoints[{index}]"), reason))?;
            }
            if waypoints.iter().all(|point| *point == waypoints[0]) {
                return Err(("waypoint_loop.waypoints".into(), "loop has zero length".into()));
            }
            check_non_negative(*speed).map_err(|reason| ("waypoint_loop.speed".into(), reason))?;
            check_finite(*offset).map_err(|reason| ("waypoint_loop.offset".into(), reason))
        }
    }
}

/// Axis-aligned bounding box `[min, max]` of some shapes.
pub(crate) fn bounding_box(shapes: &[Shape]) -> [[f32; 2]; 2] {
    let mut min = [f32::INFINITY; 2];
    let mut max = [f32::NEG_INFINITY; 2];
    let mut add = |point: [f32; 2]| {
        for axis in 0..2 {
            min[axis] = min[axis].min(point[axis]);
            max[axis] = max[axis].max(point[axis]);
        }
    };
    for shape in shapes {
        match shape {
            Shape::Circle { centre, radius } => {
                add([centre[0] - radius, centre[1] - radius]);
                add([centre[0] + radius, centre[1] + radius]);
            }
            Shape::Polygon { points } => points.iter().copied().for_each(&mut add),
            Shape::Box { .. } | Shape::Segment { .. } => {
                let (centre, half, angle) = shape_box(shape).expect("boxes and segments are boxes");
                let (sin, cos) = angle.sin_cos();
                for (sx, sy) in [(-1.0, -1.0), (-1.0, 1.0), (1.0, -1.0), (1.0, 1.0)] {
                    let local = [sx * half[0], sy * half[1]];
                    add([centre[0] + cos * local[0] - sin * local[1], centre[1] + sin * local[0] + cos * local[1]]);
                }
            }
        }
    }
    [min, max]
}

/// Centre, half extents and angle of a box or segment shape.
pub(crate) fn shape_box(shape: &Shape) -> Option<([f32; 2], [f32; 2], f32)> {
    match shape {
        Shape::Box { centre, size, angle } => Some((*centre, [size[0] / 2.0, size[1] / 2.0], *angle)),
        Shape::Segment { from, to, thickness } => {
            let dx = to[0] - from[0];
            let dy = to[1] - from[1];
            Some((
                [(from[0] + to[0]) / 2.0, (from[1] + to[1]) / 2.0],
                [dx.hypot(dy) / 2.0, thickness / 2.0],
                dy.atan2(dx),
            ))
        }
        Shape::Circle { .. } | Shape::Polygon { .. } => None,
    }
}
