//! The rapier2d side: colliders for walls and obstacles, the BVHs that scene queries run on,
//! laser ray casts, the footprint intersection test, and analytic moving-obstacle poses.
//!
//! Only this module names rapier2d. The robot itself is not a collider but a query shape, so
//! rays never hit it and no contact bookkeeping is needed. Walls and static obstacles are
//! standalone (fixed) colliders; each moving group is a kinematic position-based rigid body
//! carrying its shapes' colliders, posed from simulated time (no physics step runs, so the
//! colliders' world poses are written together with their body's).
//!
//! Rapier's [`QueryPipeline`] runs over two parry [`Bvh`]s owned here, whose leaf `i` is the
//! collider with arena index `i` (the layout `BroadPhaseBvh` uses): one built once for the
//! static shapes, one for the moving obstacles. Moving leaves carry a fattened AABB
//! (change-detection margin), and the small moving tree is refitted only when an obstacle leaves
//! its fat box. That is all `BroadPhaseBvh::update` would do here, without the collision pairs
//! it also maintains and nobody needs, and the static tree stays optimal while obstacles travel.
//! Nothing allocates after construction.

use rapier2d::dynamics::{RigidBodyBuilder, RigidBodyHandle, RigidBodySet};
use rapier2d::geometry::{
    Aabb, BoundingVolume, Bvh, BvhBuildStrategy, ColliderBuilder, ColliderHandle, ColliderSet, Cuboid, Ray,
};
use rapier2d::math::{Pose as Pose2, Vector};
use rapier2d::parry::partitioning::{BvhLeafUpdateStatus, BvhWorkspace};
use rapier2d::parry::query::DefaultQueryDispatcher;
use rapier2d::pipeline::{QueryFilter, QueryPipeline};

use crate::arena::{ArenaSpec, Motion, Shape, shape_box};
use crate::robot::{
    FOOTPRINT_HALF_WIDTH, FOOTPRINT_MAX_X, FOOTPRINT_MIN_X, LASER_OFFSET_X, N_BEAMS, RobotPose, beam_directions,
};

/// Fattening of moving obstacles' BVH leaves, m: the tree is refitted only when an obstacle
/// leaves its fat box (every few steps at the arenas' speeds).
const MOVING_LEAF_MARGIN: f32 = 0.05;

/// A moving obstacle's motion in f64, ready to evaluate.
#[derive(Clone, Debug)]
enum CompiledMotion {
    Rotation {
        pivot: [f64; 2],
        rate: f64,
    },
    WaypointLoop {
        waypoints: Vec<[f64; 2]>,
        /// `cumulative[i]` = arc length from `waypoints[0]` to `waypoints[i]`; one extra entry
        /// for the closing segment back to `waypoints[0]`.
        cumulative: Vec<f64>,
        speed: f64,
        offset: f64,
        /// Loop position at `t = 0`.
        origin: [f64; 2],
    },
}

impl CompiledMotion {
    fn new(motion: &Motion) -> CompiledMotion {
        match motion {
            Motion::Rotation { pivot, rate } => {
                CompiledMotion::Rotation { pivot: [f64::from(pivot[0]), f64::from(pivot[1])], rate: f64::from(*rate) }
            }
            Motion::WaypointLoop { waypoints, speed, offset } => {
                let waypoints: Vec<[f64; 2]> =
                    waypoints.iter().map(|point| [f64::from(point[0]), f64::from(point[1])]).collect();
                let mut cumulative = Vec::with_capacity(waypoints.len() + 1);
                let mut length = 0.0;
                cumulative.push(0.0);
                for i in 0..waypoints.len() {
                    let a = waypoints[i];
                    let b = waypoints[(i + 1) % waypoints.len()];
                    length += (b[0] - a[0]).hypot(b[1] - a[1]);
                    cumulative.push(length);
                }
                let mut motion = CompiledMotion::WaypointLoop {
                    waypoints,
                    cumulative,
                    speed: f64::from(*speed),
                    offset: f64::from(*offset),
                    origin: [0.0; 2],
                };
                let origin = motion.loop_point(0.0);
                if let CompiledMotion::WaypointLoop { origin: slot, .. } = &mut motion {
                    *slot = origin;
                }
                motion
            }
        }
    }

    /// Point on the loop at time `t` (waypoint loops only).
    fn loop_point(&self, time: f64) -> [f64; 2] {
        let CompiledMotion::WaypointLoop { waypoints, cumulative, speed, offset, .. } = self else {
            unreachable!("loop_point called on a rotation");
        };
        let length = *cumulative.last().expect("a loop has segments");
        let arc = (offset + speed * time).rem_euclid(length);
        // Segment i runs from cumulative[i] to cumulative[i + 1]; zero-length ones are skipped.
        let segment = cumulative[1..].iter().position(|end| arc < *end).unwrap_or(waypoints.len() - 1);
        let a = waypoints[segment];
        let b = waypoints[(segment + 1) % waypoints.len()];
        let segment_length = cumulative[segment + 1] - cumulative[segment];
        let fraction = if segment_length > 0.0 { (arc - cumulative[segment]) / segment_length } else { 0.0 };
        [a[0] + (b[0] - a[0]) * fraction, a[1] + (b[1] - a[1]) * fraction]
    }

    /// The rigid transform from `t = 0` to time `t`.
    fn transform_at(&self, time: f64) -> RigidTransform {
        match self {
            CompiledMotion::Rotation { pivot, rate } => {
                let angle = (rate * time).rem_euclid(std::f64::consts::TAU);
                let (sin, cos) = angle.sin_cos();
                RigidTransform { pivot: *pivot, cos, sin, angle, shift: [0.0; 2] }
            }
            CompiledMotion::WaypointLoop { origin, .. } => {
                let point = self.loop_point(time);
                RigidTransform {
                    pivot: [0.0; 2],
                    cos: 1.0,
                    sin: 0.0,
                    angle: 0.0,
                    shift: [point[0] - origin[0], point[1] - origin[1]],
                }
            }
        }
    }

    /// World pose at time `t` of a shape whose pose at `t = 0` is (`translation`, `angle`).
    #[cfg(test)]
    fn pose_at(&self, time: f64, translation: [f64; 2], angle: f64) -> ([f64; 2], f64) {
        self.transform_at(time).apply(translation, angle)
    }
}

/// Rotation by `angle` about `pivot`, then translation by `shift`.
#[derive(Clone, Copy, Debug)]
struct RigidTransform {
    pivot: [f64; 2],
    cos: f64,
    sin: f64,
    angle: f64,
    shift: [f64; 2],
}

impl RigidTransform {
    const IDENTITY: RigidTransform =
        RigidTransform { pivot: [0.0; 2], cos: 1.0, sin: 0.0, angle: 0.0, shift: [0.0; 2] };

    fn apply(&self, translation: [f64; 2], angle: f64) -> ([f64; 2], f64) {
        let dx = translation[0] - self.pivot[0];
        let dy = translation[1] - self.pivot[1];
        (
            [
                self.pivot[0] + self.cos * dx - self.sin * dy + self.shift[0],
                self.pivot[1] + self.sin * dx + self.cos * dy + self.shift[1],
            ],
            angle + self.angle,
        )
    }
}

/// One moving collider and its pose at `t = 0`.
#[derive(Clone, Debug)]
struct MovingCollider {
    handle: ColliderHandle,
    body: RigidBodyHandle,
    motion: usize,
    translation: [f64; 2],
    angle: f64,
}

/// Colliders plus the BVHs the scene queries run on.
pub(crate) struct World {
    /// One kinematic body per moving group (indexed by motion).
    bodies: RigidBodySet,
    group_bodies: Vec<RigidBodyHandle>,
    colliders: ColliderSet,
    /// Leaves: walls and static obstacles, never changed.
    static_bvh: Bvh,
    /// Leaves: moving obstacles, refitted when one leaves its fat box.
    moving_bvh: Bvh,
    bvh_workspace: BvhWorkspace,
    motions: Vec<CompiledMotion>,
    /// Per motion, its transform at `time` (scratch buffer).
    transforms: Vec<RigidTransform>,
    moving: Vec<MovingCollider>,
    footprint: Cuboid,
    /// (cos, sin) of each beam's angle in the robot frame.
    beam_offsets: [[f64; 2]; N_BEAMS],
    time: f64,
}

impl World {
    /// Builds the colliders of an arena (assumed field-validated) with obstacles at `t = 0`.
    pub(crate) fn new(spec: &ArenaSpec) -> World {
        let mut colliders = ColliderSet::new();
        let mut static_leaves = Vec::new();
        for shape in spec.walls.iter().chain(&spec.obstacles) {
            let handle = colliders.insert(collider_builder(shape));
            static_leaves.push((leaf_index(handle), colliders[handle].compute_aabb()));
        }
        let mut motions = Vec::with_capacity(spec.moving.len());
        let mut moving = Vec::new();
        let mut moving_leaves = Vec::new();
        let mut bodies = RigidBodySet::new();
        let mut group_bodies = Vec::with_capacity(spec.moving.len());
        for (motion_index, group) in spec.moving.iter().enumerate() {
            motions.push(CompiledMotion::new(&group.motion));
            // At t = 0 every motion is the identity, so the body starts at the origin and each
            // collider's pose relative to it is its arena pose.
            let body = bodies.insert(RigidBodyBuilder::kinematic_position_based());
            group_bodies.push(body);
            for shape in &group.shapes {
                let handle = colliders.insert_with_parent(collider_builder(shape), body, &mut bodies);
                let collider = &colliders[handle];
                let pose = collider.position();
                moving.push(MovingCollider {
                    handle,
                    body,
                    motion: motion_index,
                    translation: [f64::from(pose.translation.x), f64::from(pose.translation.y)],
                    angle: f64::from(pose.rotation.angle()),
                });
                moving_leaves.push((leaf_index(handle), collider.compute_aabb().loosened(MOVING_LEAF_MARGIN)));
            }
        }
        // The set's list of modified colliders is never drained (no physics pipeline runs);
        // `get_mut` adds a collider to it only once, so it cannot grow.
        let half_length = (FOOTPRINT_MAX_X - FOOTPRINT_MIN_X) / 2.0;
        World {
            bodies,
            group_bodies,
            colliders,
            static_bvh: build_bvh(static_leaves),
            moving_bvh: build_bvh(moving_leaves),
            bvh_workspace: BvhWorkspace::default(),
            transforms: vec![RigidTransform::IDENTITY; motions.len()],
            motions,
            moving,
            footprint: Cuboid::new(Vector::new(half_length, FOOTPRINT_HALF_WIDTH)),
            beam_offsets: beam_directions(),
            time: 0.0,
        }
    }

    /// Puts the moving obstacles where they are at simulated time `time` (s) and refreshes
    /// their BVH leaves.
    pub(crate) fn set_time(&mut self, time: f64) {
        if self.moving.is_empty() || time == self.time {
            return;
        }
        self.time = time;
        for ((transform, motion), body) in self.transforms.iter_mut().zip(&self.motions).zip(&self.group_bodies) {
            *transform = motion.transform_at(time);
            let (origin, angle) = transform.apply([0.0, 0.0], 0.0);
            let body = self.bodies.get_mut(*body).expect("moving body handles stay valid");
            body.set_position(Pose2::new(Vector::new(origin[0] as f32, origin[1] as f32), angle as f32), false);
        }
        let mut tree_changed = false;
        for moving in &self.moving {
            debug_assert!(self.colliders[moving.handle].parent() == Some(moving.body));
            let (translation, angle) = self.transforms[moving.motion].apply(moving.translation, moving.angle);
            let collider = self.colliders.get_mut(moving.handle).expect("moving collider handles stay valid");
            collider.set_position(Pose2::new(Vector::new(translation[0] as f32, translation[1] as f32), angle as f32));
            let status = self.moving_bvh.update_partially_if_present(
                collider.compute_aabb(),
                leaf_index(moving.handle) as u32,
                MOVING_LEAF_MARGIN,
            );
            tree_changed |= status != Some(BvhLeafUpdateStatus::Unchanged);
        }
        if tree_changed {
            self.moving_bvh.refit(&mut self.bvh_workspace);
        }
    }

    fn query_pipeline<'a>(&'a self, bvh: &'a Bvh) -> QueryPipeline<'a> {
        QueryPipeline {
            dispatcher: &DefaultQueryDispatcher,
            bvh,
            bodies: &self.bodies,
            colliders: &self.colliders,
            filter: QueryFilter::default(),
        }
    }

    /// Noise-free laser ranges from the laser origin of `pose`, capped at `range_cap`.
    pub(crate) fn scan(&self, pose: &RobotPose, range_cap: f32, ranges: &mut [f32; N_BEAMS]) {
        let static_query = self.query_pipeline(&self.static_bvh);
        let moving_query = (!self.moving.is_empty()).then(|| self.query_pipeline(&self.moving_bvh));
        let (sin_yaw, cos_yaw) = pose.yaw.sin_cos();
        let origin = Vector::new(
            (pose.x + f64::from(LASER_OFFSET_X) * cos_yaw) as f32,
            (pose.y + f64::from(LASER_OFFSET_X) * sin_yaw) as f32,
        );
        for (range, [cos, sin]) in ranges.iter_mut().zip(&self.beam_offsets) {
            let direction = Vector::new((cos_yaw * cos - sin_yaw * sin) as f32, (sin_yaw * cos + cos_yaw * sin) as f32);
            let ray = Ray::new(origin, direction);
            let mut distance = static_query.cast_ray(&ray, range_cap, true).map_or(range_cap, |(_, distance)| distance);
            if let Some(moving_query) = &moving_query
                && let Some((_, moving_distance)) = moving_query.cast_ray(&ray, distance, true)
            {
                distance = distance.min(moving_distance);
            }
            *range = distance;
        }
    }

    /// True when the robot footprint at `pose` overlaps any wall or obstacle.
    pub(crate) fn footprint_collides(&self, pose: &RobotPose) -> bool {
        let centre_x = f64::from(FOOTPRINT_MIN_X + FOOTPRINT_MAX_X) / 2.0;
        let (sin_yaw, cos_yaw) = pose.yaw.sin_cos();
        let shape_pose = Pose2::new(
            Vector::new((pose.x + centre_x * cos_yaw) as f32, (pose.y + centre_x * sin_yaw) as f32),
            pose.yaw as f32,
        );
        let hits = |bvh: &Bvh| self.query_pipeline(bvh).intersect_shape(shape_pose, &self.footprint).next().is_some();
        hits(&self.static_bvh) || (!self.moving.is_empty() && hits(&self.moving_bvh))
    }

    /// Distance, m, from `point` to the nearest wall or static obstacle; 0 inside one.
    pub(crate) fn static_clearance(&self, point: [f32; 2]) -> f32 {
        let point = Vector::new(point[0], point[1]);
        match self.query_pipeline(&self.static_bvh).project_point(point, f32::MAX, true) {
            Some((_, projection)) if projection.is_inside => 0.0,
            Some((_, projection)) => (projection.point - point).length(),
            None => f32::INFINITY,
        }
    }

    /// True when some moving obstacle overlaps a wall or static obstacle now.
    #[cfg(test)]
    pub(crate) fn moving_overlaps_static(&self) -> bool {
        let query = self.query_pipeline(&self.static_bvh);
        self.moving.iter().any(|moving| {
            let collider = &self.colliders[moving.handle];
            query.intersect_shape(*collider.position(), collider.shape()).next().is_some()
        })
    }

    /// Centres of the moving obstacles' shapes now, in arena order.
    pub(crate) fn moving_positions(&self) -> Vec<[f32; 2]> {
        self.moving
            .iter()
            .map(|collider| {
                let translation = self.colliders[collider.handle].translation();
                [translation.x, translation.y]
            })
            .collect()
    }
}

/// A BVH over `(leaf index, AABB)` pairs.
fn build_bvh(leaves: Vec<(usize, Aabb)>) -> Bvh {
    if leaves.len() > 2 {
        Bvh::from_iter(BvhBuildStrategy::Binned, leaves)
    } else {
        // parry 0.31's `from_iter` assumes leaf ids 0 and 1 for trees of one or two leaves.
        let mut bvh = Bvh::new();
        for (leaf, aabb) in leaves {
            bvh.insert(aabb, leaf as u32);
        }
        bvh
    }
}

/// BVH leaf index of a collider: its arena index (handles of a fresh set are 0, 1, 2, ...),
/// which is what [`QueryPipeline`] maps leaves back to colliders with.
fn leaf_index(handle: ColliderHandle) -> usize {
    handle.into_raw_parts().0 as usize
}

/// A collider for one validated shape, placed in the world.
fn collider_builder(shape: &Shape) -> ColliderBuilder {
    match shape {
        Shape::Circle { centre, radius } => {
            ColliderBuilder::ball(*radius).translation(Vector::new(centre[0], centre[1]))
        }
        Shape::Box { .. } | Shape::Segment { .. } => {
            let (centre, half, angle) = shape_box(shape).expect("boxes and segments are boxes");
            ColliderBuilder::cuboid(half[0], half[1]).translation(Vector::new(centre[0], centre[1])).rotation(angle)
        }
        Shape::Polygon { points } => {
            let n = points.len() as f32;
            let centre_x = points.iter().map(|point| point[0]).sum::<f32>() / n;
            let centre_y = points.iter().map(|point| point[1]).sum::<f32>() / n;
            let local: Vec<Vector> =
                points.iter().map(|point| Vector::new(point[0] - centre_x, point[1] - centre_y)).collect();
            ColliderBuilder::convex_hull(&local)
                .expect("validated polygons are convex and non-degenerate")
                .translation(Vector::new(centre_x, centre_y))
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn waypoint_loop_position_at_known_times() {
        // Square loop of side 1 at 0.5 m/s: 8 s per lap.
        let motion = CompiledMotion::new(&Motion::WaypointLoop {
            waypoints: vec![[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]],
            speed: 0.5,
            offset: 0.0,
        });
        let cases = [
            (0.0, [0.0, 0.0]),
            (1.0, [0.5, 0.0]),
            (2.0, [1.0, 0.0]),
            (3.0, [1.0, 0.5]),
            (5.0, [0.5, 1.0]),
            (7.5, [0.0, 0.25]),
            (8.0, [0.0, 0.0]),
            (9.0, [0.5, 0.0]),
        ];
        for (time, expected) in cases {
            let point = motion.loop_point(time);
            assert!(
                (point[0] - expected[0]).abs() < 1e-12 && (point[1] - expected[1]).abs() < 1e-12,
                "t = {time}: {point:?} != {expected:?}"
            );
        }
    }

    #[test]
    fn waypoint_loop_offset_shifts_start() {
        let motion = CompiledMotion::new(&Motion::WaypointLoop {
            waypoints: vec![[0.0, 0.0], [2.0, 0.0]],
            speed: 1.0,
            offset: 1.0,
        });
        // Shape at (5, 5) at t = 0, loop point (1, 0); after 2 s the loop point is (1, 0)
        // again on the way back (arc 3 of 4), after 1 s it is (2, 0).
        let (position, _) = motion.pose_at(1.0, [5.0, 5.0], 0.0);
        assert!((position[0] - 6.0).abs() < 1e-12 && (position[1] - 5.0).abs() < 1e-12);
        let (position, _) = motion.pose_at(2.0, [5.0, 5.0], 0.0);
        assert!((position[0] - 5.0).abs() < 1e-12 && (position[1] - 5.0).abs() < 1e-12);
    }

    #[test]
    fn builtin_moving_obstacles_are_visible_and_never_outrun_the_robot() {
        // An obstacle the laser can miss between two beams, or one faster than the robot, makes
        // an arena unlearnable: the robot can neither see it coming nor get away. A circle of radius r at range d
        // spans 2 asin(r / d); it meets a beam at any bearing while that is at least the
        // beam spacing, so every moving circle must be seen from this far at any bearing.
        const SEEN_FROM: f64 = 0.5;
        let spacing = std::f64::consts::TAU / (N_BEAMS - 1) as f64;
        let robot_speed = f64::from(crate::robot::LINEAR_VELOCITY);
        for name in ArenaSpec::builtin_names() {
            let spec = ArenaSpec::builtin(name).unwrap();
            for group in &spec.moving {
                let motion = CompiledMotion::new(&group.motion);
                for shape in &group.shapes {
                    let Shape::Circle { centre, radius } = shape else { continue };
                    let radius = f64::from(*radius);
                    assert!(
                        2.0 * (radius / SEEN_FROM).asin() >= spacing,
                        "{name}: a moving circle of r {radius} m is not seen from {SEEN_FROM} m at every bearing"
                    );
                    let centre = [f64::from(centre[0]), f64::from(centre[1])];
                    for tick in 0..6000 {
                        let time = f64::from(tick) * 0.1;
                        let (a, _) = motion.pose_at(time, centre, 0.0);
                        let (b, _) = motion.pose_at(time + 0.01, centre, 0.0);
                        let speed = (b[0] - a[0]).hypot(b[1] - a[1]) / 0.01;
                        assert!(speed <= robot_speed, "{name}: a moving circle runs at {speed:.3} m/s at t = {time}");
                    }
                }
            }
        }
    }

    #[test]
    fn test_arena_obstacles_never_move_through_static_shapes() {
        // The spec warns that env4's Gazebo paths may cross inner walls (teleporting); the
        // waypoint polylines themselves stay clear, like the test arenas' obstacles.
        for name in ["env3", "env4", "test2", "test3"] {
            let spec = ArenaSpec::builtin(name).unwrap();
            let mut world = World::new(&spec);
            for tick in 0..=6000 {
                let time = f64::from(tick) * 0.1;
                world.set_time(time);
                assert!(!world.moving_overlaps_static(), "{name}: overlap at t = {time}");
            }
        }
        // Control: a post on env3's orbit (radius 0.849 m) is hit within a revolution.
        let mut spec = ArenaSpec::builtin("env3").unwrap();
        spec.obstacles.push(Shape::Circle { centre: [0.0, 0.849], radius: 0.02 });
        let mut world = World::new(&spec);
        let hit_at = (0..=400).map(|tick| f64::from(tick) * 0.1).find(|time| {
            world.set_time(*time);
            world.moving_overlaps_static()
        });
        // (0.6, 0.6) starts at 45° and reaches 90° after π/4 / 0.15708 = 5.0 s; the radii
        // (0.15 + 0.02 m, 0.2 rad of orbit) make contact 1.3 s earlier.
        let hit_at = hit_at.expect("the orbit crosses the post");
        assert!((3.5..=4.0).contains(&hit_at), "{hit_at}");
    }

    #[test]
    fn rotation_pose_at_quarter_turn() {
        let motion = CompiledMotion::new(&Motion::Rotation { pivot: [1.0, 0.0], rate: 0.5 });
        // π s at 0.5 rad/s = π/2 CCW: (2, 0) -> (1, 1), orientation +π/2.
        let (position, angle) = motion.pose_at(std::f64::consts::PI, [2.0, 0.0], 0.0);
        assert!((position[0] - 1.0).abs() < 1e-12 && (position[1] - 1.0).abs() < 1e-12);
        assert!((angle - std::f64::consts::FRAC_PI_2).abs() < 1e-12);
    }
}
