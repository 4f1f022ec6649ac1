//! Behaviour of `Env` through the public API: laser, kinematics, rewards, goals, moving
//! obstacles, episode ends, determinism, geodesic distances.

use std::f64::consts::{FRAC_PI_4, PI, TAU};

use lfrl_sim::{ArenaSpec, Env, LASER_OFFSET_X, N_ACTIONS, N_BEAMS, Observation, Pose, Shape, SimConfig};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

fn builtin_env(name: &str) -> Env {
    Env::new(ArenaSpec::builtin(name).expect("builtin"), SimConfig::default()).expect("valid")
}

fn env_with(name: &str, config: SimConfig) -> Env {
    Env::new(ArenaSpec::builtin(name).expect("builtin"), config).expect("valid")
}

/// `base` with a new start pose and its obstacles replaced by `obstacles`.
fn custom_arena(base: &str, start: Pose, obstacles: Vec<Shape>) -> ArenaSpec {
    let mut arena = ArenaSpec::builtin(base).expect("builtin");
    arena.name = "custom".into();
    arena.start = start;
    arena.obstacles = obstacles;
    arena.moving.clear();
    arena.validate().expect("valid custom arena");
    arena
}

fn segment(from: [f32; 2], to: [f32; 2]) -> Shape {
    Shape::Segment { from, to, thickness: 0.05 }
}

fn beam_angle(index: usize) -> f64 {
    index as f64 * TAU / 23.0
}

#[test]
fn env1_laser_from_origin_matches_hand_computed_square() {
    let env = builtin_env("env1");
    let observation = env.observation();
    // Laser origin (-0.032, 0); inner wall faces at x = ±1.85, y = ±1.85.
    for (index, range) in observation[..N_BEAMS].iter().enumerate() {
        let (sin, cos) = beam_angle(index).sin_cos();
        let to_x = if cos > 1e-12 {
            (1.85 + 0.032) / cos
        } else if cos < -1e-12 {
            (1.85 - 0.032) / -cos
        } else {
            f64::INFINITY
        };
        let to_y = if sin.abs() > 1e-12 { 1.85 / sin.abs() } else { f64::INFINITY };
        let expected = to_x.min(to_y).min(3.5);
        assert!((f64::from(*range) - expected).abs() < 1e-4, "beam {index}: {range} != {expected}");
    }
    // Ray 0 and ray 23 both point straight ahead: 1.85 + 0.032.
    assert!((observation[0] - 1.882).abs() < 1e-5);
    assert!((observation[23] - 1.882).abs() < 1e-5);
}

#[test]
fn env2_ray_towards_cylinder() {
    let mut env = builtin_env("env2");
    // Put the laser origin at (0, 0) facing the cylinder at (0.6, 0.6), radius 0.15.
    let offset = -f64::from(LASER_OFFSET_X);
    env.set_pose(Pose {
        x: (offset * FRAC_PI_4.cos()) as f32,
        y: (offset * FRAC_PI_4.sin()) as f32,
        yaw: FRAC_PI_4 as f32,
    });
    let expected = 0.6 * 2f64.sqrt() - 0.15; // 0.698528
    assert!((f64::from(env.observation()[0]) - expected).abs() < 1e-4);
    assert!((f64::from(env.observation()[23]) - expected).abs() < 1e-4);

    // From the start pose, beam 3 (46.96°) passes 0.053 m from that cylinder's centre.
    env.reset(Some(0));
    let (sin, cos) = beam_angle(3).sin_cos();
    let centre = [0.6 + 0.032, 0.6]; // relative to the laser origin
    let along = centre[0] * cos + centre[1] * sin;
    let miss_squared = centre[0] * centre[0] + centre[1] * centre[1] - along * along;
    let expected = along - (0.15f64 * 0.15 - miss_squared).sqrt(); // 0.7295
    assert!((f64::from(env.observation()[3]) - expected).abs() < 1e-4);
    // Beam 9 (140.9°) passes 0.108 m from the cylinder at (-0.6, 0.6) and is the closest.
    let (sin, cos) = beam_angle(9).sin_cos();
    let centre = [-0.6 + 0.032, 0.6];
    let along = centre[0] * cos + centre[1] * sin;
    let miss_squared = centre[0] * centre[0] + centre[1] * centre[1] - along * along;
    let expected = along - (0.15f64 * 0.15 - miss_squared).sqrt(); // 0.7149
    assert!((f64::from(env.observation()[9]) - expected).abs() < 1e-4);
    assert_eq!(env.observation()[26], 0.71);
    assert_eq!(env.observation()[27], 9.0);
}

#[test]
fn observation_goal_terms_are_rounded() {
    let mut env = builtin_env("env1");
    env.set_pose(Pose { x: 0.123, y: -0.456, yaw: 2.9 });
    let observation = env.observation();
    // Goal (0.6, 0): bearing atan2(0.456, 0.477) = 0.76281; heading 0.76281 - 2.9 = -2.13719.
    assert_eq!(observation[24], -2.14);
    assert_eq!(observation[25], 0.66); // hypot(0.477, 0.456) = 0.65990
    let min_index = (0..N_BEAMS).min_by(|a, b| observation[*a].total_cmp(&observation[*b])).unwrap();
    assert_eq!(observation[27], min_index as f32);
    assert_eq!(observation[26], (observation[min_index] * 100.0).round() / 100.0);
}

#[test]
fn unicycle_moves_exactly_along_the_arc() {
    let mut env = builtin_env("env1");
    env.step(0); // ω = +1.5 rad/s for 0.2 s from (0, 0, 0): radius 0.1 m, 0.3 rad
    let pose = env.pose();
    assert!((f64::from(pose.x) - 0.1 * 0.3f64.sin()).abs() < 1e-6);
    assert!((f64::from(pose.y) - 0.1 * (1.0 - 0.3f64.cos())).abs() < 1e-6);
    assert!((f64::from(pose.yaw) - 0.3).abs() < 1e-6);
    env.step(2); // straight 0.03 m at yaw 0.3
    let after = env.pose();
    assert!((f64::from(after.x - pose.x) - 0.03 * 0.3f64.cos()).abs() < 1e-6);
    assert!((f64::from(after.y - pose.y) - 0.03 * 0.3f64.sin()).abs() < 1e-6);
    // Twenty full-left steps turn 6 rad, wrapped into (-π, π]: 6 - 2π.
    for _ in 0..19 {
        env.step(0);
    }
    let yaw = f64::from(env.pose().yaw);
    let expected = 6.0 - TAU;
    assert!((yaw - expected).abs() < 1e-5, "{yaw} != {expected}");
    assert!((env.time() - 4.2).abs() < 1e-6);
    assert_eq!(env.episode_steps(), 21);
}

#[test]
fn step_reward_matches_robotis_formula() {
    // Start facing the goal (0.6, 0): heading 0, goal_distance 0.6.
    let mut env = builtin_env("env1");
    assert_eq!(env.observation()[24], 0.0);
    let step = env.step(2);
    // Straight: distance 0.57, heading 0, tr[2] = 1 -> round(5, 2) * 2^(0.57 / 0.6).
    let expected = 5.0 * 2f64.powf(0.57 / 0.6);
    assert!((f64::from(step.reward) - expected).abs() < 1e-4, "{}", step.reward);
    assert!(!step.terminated && !step.truncated && !step.goal_reached && !step.collision);

    // Same start, action 0 (full left): heading after the step is -0.3 + small bearing change.
    let mut env = env_with("env1", SimConfig::default());
    let step = env.step(0);
    assert!(!step.collision);
    let observation = env.observation();
    let heading = f64::from(observation[24]);
    let distance = f64::from(observation[25]);
    let shaping = 1.0 - 2.0 * (heading + (0.0 - 2.0) * PI / 8.0).abs() / PI;
    let expected = ((shaping * 5.0) * 100.0).round() / 100.0 * 2f64.powf(distance / 0.6);
    assert!((f64::from(step.reward) - expected).abs() < 1e-3, "{} != {expected}", step.reward);
}

#[test]
fn proximity_penalty_in_env4() {
    let mut env = builtin_env("env4");
    // Face Wall_9 (x ∈ [-1.577, -1.427]) from 0.4 m: min range < 0.5 -> -5 added.
    env.set_pose(Pose { x: -1.0, y: 0.0, yaw: PI as f32 });
    let step = env.step(2);
    let observation = env.observation();
    assert!(observation[26] < 0.5);
    let heading = f64::from(observation[24]);
    let shaping = 1.0 - 2.0 * heading.abs() / PI;
    let rate = 2f64.powf(f64::from(observation[25]) / 1.3); // goal_distance from (-0.7, 0)
    let expected = ((shaping * 5.0) * 100.0).round() / 100.0 * rate - 5.0;
    assert!((f64::from(step.reward) - expected).abs() < 1e-3, "{} != {expected}", step.reward);
}

#[test]
fn driving_into_a_wall_collides_by_the_laser_rule() {
    let mut env = builtin_env("env1");
    let mut collision_step = None;
    for step_index in 1..=100 {
        let step = env.step(2);
        if step.collision {
            collision_step = Some(step_index);
            assert!(step.terminated && !step.truncated && !step.goal_reached);
            assert_eq!(step.reward, -200.0);
            break;
        }
        if step.goal_reached {
            assert_eq!(step.reward, 200.0);
        }
    }
    // x = 0.03 n; ray 0 = 1.85 - (x - 0.032) drops below 0.13 at n = 59 (x = 1.77, 0.112 m).
    assert_eq!(collision_step, Some(59));
    assert!(env.observation()[0] < 0.13);
}

#[test]
fn thin_obstacle_between_beams_collides_by_footprint() {
    // A 5 mm post inside the footprint once the robot stands at (0, 0), 53° off the laser
    // axis: beams at 47.0° and 62.6° pass 12 and 18 mm from it.
    let arena = custom_arena(
        "env1",
        Pose { x: -1.0, y: -1.0, yaw: 0.0 },
        vec![Shape::Circle { centre: [0.035, 0.09], radius: 0.005 }],
    );
    let mut env = Env::new(arena, SimConfig::default()).unwrap();
    env.set_pose(Pose { x: -0.03, y: 0.0, yaw: 0.0 });
    assert!(!env.footprint_collides());
    let step = env.step(2);
    assert!(env.observation()[26] >= 0.13, "laser alone would miss it");
    assert!(step.collision && step.terminated);
    assert!(env.footprint_collides());
}

#[test]
fn terminated_and_truncated_stay_apart() {
    // Spinning in place never collides: the 10th step truncates.
    let config = SimConfig { step_limit: Some(10), ..SimConfig::default() };
    let mut env = env_with("env1", config);
    for step_index in 1..=10 {
        let step = env.step(0);
        assert!(!step.terminated);
        assert_eq!(step.truncated, step_index == 10);
    }
    // Collision exactly on the step limit: terminated, not truncated.
    let config = SimConfig { step_limit: Some(59), ..SimConfig::default() };
    let mut env = env_with("env1", config);
    let last = (0..59).map(|_| env.step(2)).last().unwrap();
    assert!(last.collision && last.terminated && !last.truncated);
    // The arena's limit applies without an override.
    let mut default_env = builtin_env("env1");
    let truncated_at = (1..=600).find(|_| default_env.step(0).truncated);
    assert_eq!(truncated_at, Some(500));
}

#[test]
fn goal_reached_respawns_and_continues() {
    let mut env = builtin_env("env1");
    // Two straight steps short of the goal: 0.6 - 0.03 n < 0.195 at n = 14 (0.18).
    let mut reached_at = None;
    for step_index in 1..=20 {
        let step = env.step(2);
        if step.goal_reached {
            reached_at = Some(step_index);
            assert_eq!(step.reward, 200.0);
            assert!(!step.terminated && !step.truncated);
            break;
        }
    }
    assert_eq!(reached_at, Some(14));
    let goal = env.goal();
    assert_ne!(goal, [0.6, 0.0]);
    // The observation already describes the new goal.
    let pose = env.pose();
    let distance = (goal[0] - pose.x).hypot(goal[1] - pose.y);
    assert!((env.observation()[25] - distance).abs() < 0.006);

    // With end_at_goal the same step terminates.
    let config = SimConfig { end_at_goal: true, ..SimConfig::default() };
    let mut env = env_with("env1", config);
    let step = (0..14).map(|_| env.step(2)).last().unwrap();
    assert!(step.goal_reached && step.terminated && !step.collision);
}

#[test]
fn goal_needs_the_rounded_distance_below_0_2() {
    // ROBOTIS: round(hypot(...), 2) < 0.2. One straight step (0.03 m) towards the goal (0.6, 0)
    // ends 0.196 m away (0.20: not reached) or 0.194 m away (0.19: reached).
    let mut env = builtin_env("env1");
    env.set_pose(Pose { x: 0.6 - 0.226, y: 0.0, yaw: 0.0 });
    let step = env.step(2);
    assert!(!step.goal_reached && !step.terminated, "{step:?}");
    assert_eq!(env.observation()[25], 0.2);
    assert_eq!(env.goal(), [0.6, 0.0]);

    let mut env = builtin_env("env1");
    env.set_pose(Pose { x: 0.6 - 0.224, y: 0.0, yaw: 0.0 });
    let step = env.step(2);
    assert!(step.goal_reached && step.reward == 200.0, "{step:?}");
    assert_ne!(env.goal(), [0.6, 0.0]);
}

/// Walks the goal sequence by teleporting onto each goal and stepping.
fn goal_sequence(env: &mut Env, count: usize) -> Vec<[f32; 2]> {
    let mut goals = vec![env.goal()];
    while goals.len() < count {
        let goal = env.goal();
        env.set_pose(Pose { x: goal[0], y: goal[1], yaw: 0.0 });
        let step = env.step(2);
        assert!(step.goal_reached && !step.collision, "goal {goal:?}: {step:?}");
        goals.push(env.goal());
    }
    goals
}

#[test]
fn grid_rule_never_returns_a_rejected_point() {
    let mut env = builtin_env("env2");
    let goals = goal_sequence(&mut env, 3000);
    assert_eq!(goals[0], [0.6, 0.0]);
    let centres = [[0.6, 0.6], [0.6, -0.6], [-0.6, 0.6], [-0.6, -0.6], [0.0, 0.0]];
    for pair in goals.windows(2) {
        let [last, goal] = [pair[0], pair[1]];
        // On the 0.1 grid of [-1.2, 1.2].
        for value in goal {
            let tenths = value * 10.0;
            assert!((tenths - tenths.round()).abs() < 1e-4 && tenths.abs() <= 12.0 + 1e-4);
        }
        for centre in centres {
            let inside = (goal[0] - centre[0]).abs() <= 0.4 + 1e-6 && (goal[1] - centre[1]).abs() <= 0.4 + 1e-6;
            assert!(!inside, "{goal:?} in the box of {centre:?}");
        }
        let close = (goal[0] - last[0]).abs() < 1.0 - 1e-6 && (goal[1] - last[1]).abs() < 1.0 - 1e-6;
        assert!(!close, "{goal:?} too close to {last:?}");
    }
    // The ROBOTIS filter keeps 256 of the 625 grid points (exact boundaries excluded).
    assert_eq!(env.goal_candidates().len(), 256);
}

#[test]
fn list_rule_never_repeats_the_last_index() {
    // env4 without its cylinders, so that teleporting onto goals never meets one.
    let mut arena = ArenaSpec::builtin("env4").unwrap();
    arena.moving.clear();
    let mut env = Env::new(arena, SimConfig::default()).unwrap();
    let points = env.goal_candidates();
    assert_eq!(points.len(), 13);
    let goals = goal_sequence(&mut env, 2000);
    let mut counts = [0usize; 13];
    for pair in goals.windows(2) {
        assert_ne!(pair[0], pair[1]);
        let index = points.iter().position(|point| *point == pair[1]).expect("from the list");
        counts[index] += 1;
    }
    // Index 0 (the initial goal) is never drawn first but appears later; all indices appear.
    assert_ne!(goals[1], [0.6, 0.0]);
    assert!(counts.iter().all(|count| *count > 80), "{counts:?}");
}

#[test]
fn reset_semantics() {
    let mut env = builtin_env("env3");
    for _ in 0..30 {
        env.step(1);
    }
    let goal_before = env.goal();
    let moved = env.obstacle_positions();
    env.reset(None);
    assert_eq!(env.goal(), goal_before);
    assert_eq!(env.episode_steps(), 0);
    assert_eq!(env.time(), 0.0);
    assert_eq!(env.pose(), ArenaSpec::builtin("env3").unwrap().start);
    let at_zero = env.obstacle_positions();
    assert_ne!(moved, at_zero);
    let expected = [[-0.6, -0.6], [-0.6, 0.6], [0.6, -0.6], [0.6, 0.6]];
    for (position, expected) in at_zero.iter().zip(expected) {
        assert!((position[0] - expected[0]).abs() < 1e-6 && (position[1] - expected[1]).abs() < 1e-6);
    }
    // A seeded reset restores the initial goal; random_first_goal draws one instead.
    goal_sequence(&mut env, 3);
    assert_ne!(env.goal(), [0.6, 0.0]);
    env.reset(Some(5));
    assert_eq!(env.goal(), [0.6, 0.0]);
    let config = SimConfig { random_first_goal: true, ..SimConfig::default() };
    let mut env = env_with("env4", config);
    let first_goals: Vec<[f32; 2]> = (0..20)
        .map(|seed| {
            env.reset(Some(seed));
            env.goal()
        })
        .collect();
    assert!(first_goals.iter().all(|goal| *goal != [0.6, 0.0]));
    assert!(first_goals.iter().any(|goal| *goal != first_goals[0]));
    env.reset(Some(3));
    let again = env.goal();
    env.reset(Some(3));
    assert_eq!(env.goal(), again);
}

#[test]
fn env3_cylinders_rotate_rigidly_about_the_centre() {
    // The built-in env3 at one revolution per 40 s, the nominal file at 0.5 rad/s.
    let nominal = ArenaSpec::from_toml_str(include_str!("../../../arenas/env3-nominal.toml")).unwrap();
    let nominal = Env::new(nominal, SimConfig::default()).unwrap();
    for (mut env, rate) in [(builtin_env("env3"), 0.15708), (nominal, 0.5)] {
        check_rotation(&mut env, rate);
    }
}

fn check_rotation(env: &mut Env, rate: f64) {
    let initial = [[-0.6f64, -0.6], [-0.6, 0.6], [0.6, -0.6], [0.6, 0.6]];
    for step_index in 1..=80 {
        env.step(step_index % N_ACTIONS);
        let time = 0.2 * f64::from(step_index as u32);
        let (sin, cos) = (rate * time).sin_cos();
        for (position, start) in env.obstacle_positions().iter().zip(initial) {
            let expected = [cos * start[0] - sin * start[1], sin * start[0] + cos * start[1]];
            assert!(
                (f64::from(position[0]) - expected[0]).abs() < 1e-5
                    && (f64::from(position[1]) - expected[1]).abs() < 1e-5,
                "t = {time}: {position:?} != {expected:?}"
            );
        }
    }
}

#[test]
fn env4_cylinders_follow_the_waypoint_loops() {
    let mut env = builtin_env("env4");
    let config = env.config().clone();
    assert_eq!(config, SimConfig::default());
    // obstacle_1: (2, 2) -> (1.5, 0.8) is 1.3 m long; at 0.1 m/s, t = 10 s is 1.0 m along it.
    // obstacle_2: (-2, -2) -> (-1.3, -2.1) is 0.70711 m; at t = 10 s, 0.29289 m along the next
    // segment (-1.3, -2.1) -> (-0.4, -1.2) (length 1.27279).
    for _ in 0..50 {
        env.step(0); // spinning in place stays clear of everything
    }
    assert!((env.time() - 10.0).abs() < 1e-5);
    let positions = env.obstacle_positions();
    let first = [2.0 - 0.5 / 1.3, 2.0 - 1.2 / 1.3];
    let second_fraction = (1.0 - 0.7f64.hypot(0.1)) / 0.9f64.hypot(0.9);
    let second = [-1.3 + 0.9 * second_fraction, -2.1 + 0.9 * second_fraction];
    assert!((f64::from(positions[0][0]) - first[0]).abs() < 1e-5);
    assert!((f64::from(positions[0][1]) - first[1]).abs() < 1e-5);
    assert!((f64::from(positions[1][0]) - second[0]).abs() < 1e-5, "{positions:?}");
    assert!((f64::from(positions[1][1]) - second[1]).abs() < 1e-5, "{positions:?}");
}

fn rollout(name: &str, seed: u64, steps: usize) -> Vec<(Observation, u32)> {
    let config = SimConfig { laser_noise_std: 0.01, ..SimConfig::default() };
    let mut env = env_with(name, config);
    let mut actions = ChaCha8Rng::seed_from_u64(99);
    let mut trace = Vec::with_capacity(steps);
    env.reset(Some(seed));
    for _ in 0..steps {
        let step = env.step(actions.random_range(0..N_ACTIONS));
        trace.push((*env.observation(), step.reward.to_bits()));
        if step.terminated || step.truncated {
            env.reset(None);
        }
    }
    trace
}

#[test]
fn same_seed_same_episode_bit_for_bit() {
    for name in ["env3", "test2"] {
        let first = rollout(name, 7, 3000);
        let second = rollout(name, 7, 3000);
        let bits = |trace: &[(Observation, u32)]| -> Vec<u32> {
            trace
                .iter()
                .flat_map(|(observation, reward)| observation.iter().map(|value| value.to_bits()).chain([*reward]))
                .collect()
        };
        assert_eq!(bits(&first), bits(&second), "{name}");
        let other_seed = rollout(name, 8, 3000);
        assert_ne!(bits(&first), bits(&other_seed), "{name}: the noise must depend on the seed");
    }
}

#[test]
fn noisy_readings_are_clamped() {
    let config = SimConfig { laser_range: 1.0, laser_noise_std: 0.05, ..SimConfig::default() };
    let mut env = env_with("env2", config);
    for step_index in 0..300 {
        let step = env.step(step_index % N_ACTIONS);
        for range in &env.observation()[..N_BEAMS] {
            assert!((0.12..=1.0).contains(range), "{range}");
        }
        if step.terminated || step.truncated {
            env.reset(None);
        }
    }
    // From the start most beams see nothing within 1 m and read exactly the cap.
    env.reset(Some(1));
    let capped = env.observation()[..N_BEAMS].iter().filter(|range| **range == 1.0).count();
    assert!(capped >= 12, "{capped}");
}

#[test]
#[should_panic(expected = "action 5 is out of range")]
fn invalid_action_panics() {
    builtin_env("env1").step(5);
}

#[test]
fn geodesic_distances() {
    let env1 = builtin_env("env1");
    assert!((env1.geodesic_distance([0.0, 0.0], [1.0, 0.0]).unwrap() - 1.0).abs() < 1e-6);
    assert_eq!(env1.geodesic_distance([0.0, 0.0], [1.9, 0.0]), None, "inside the wall");

    // env4: Wall_21 (x ∈ [0.129, 0.279], y ∈ [-0.285, 0.715]) stands between the start and
    // (0.6, 0). Around its lower end, inflated by 0.105 m: about 0.82 + 0.36 + 0.45 = 1.63 m.
    let env4 = builtin_env("env4");
    let around = env4.geodesic_distance([-0.7, 0.0], [0.6, 0.0]).unwrap();
    assert!((1.5..1.7).contains(&around), "{around}");
    assert_eq!(env4.geodesic_distance([-0.7, 0.0], [0.2, 0.2]), None);

    // A closed box: unreachable inside.
    let start = Pose { x: 0.0, y: 0.0, yaw: 0.0 };
    let arena = custom_arena(
        "env1",
        start,
        vec![
            segment([0.8, 0.8], [1.6, 0.8]),
            segment([1.6, 0.8], [1.6, 1.6]),
            segment([1.6, 1.6], [0.8, 1.6]),
            segment([0.8, 1.6], [0.8, 0.8]),
        ],
    );
    let env = Env::new(arena, SimConfig::default()).unwrap();
    assert_eq!(env.geodesic_distance([0.0, 0.0], [1.2, 1.2]), None);
    assert!(env.geodesic_distance([0.0, 0.0], [-1.2, 1.2]).is_some());
}

#[test]
fn env_can_move_between_threads() {
    fn assert_send_sync<T: Send + Sync>() {}
    assert_send_sync::<Env>();
    assert_send_sync::<ArenaSpec>();
    let mut env = builtin_env("env2");
    let handle = std::thread::spawn(move || {
        env.step(2);
        env.episode_steps()
    });
    assert_eq!(handle.join().unwrap(), 1);
}

/// Why the built-in env3 does not use the nominal 0.5 rad/s: at that rate the cylinders move at
/// 0.42 m/s, and a robot at 0.15 m/s cannot cross their orbit whatever it waits for. Every timed
/// dash (circle in place k + 21 m steps, then straight) ends in a collision inside the orbit,
/// while at the built-in rate some dash gets through.
#[test]
fn env3_nominal_orbit_cannot_be_crossed_but_builtin_can() {
    let nominal = ArenaSpec::from_toml_str(include_str!("../../../arenas/env3-nominal.toml")).unwrap();
    let crossings = |arena: ArenaSpec| {
        let mut env = Env::new(arena, SimConfig::default()).unwrap();
        let mut crossed = 0;
        for k in 0..21 {
            for m in 0..4 {
                env.reset(Some(0));
                let actions = std::iter::repeat_n(0, k + 21 * m).chain(std::iter::repeat_n(2, 70));
                for action in actions {
                    let step = env.step(action);
                    let pose = env.pose();
                    if pose.x.hypot(pose.y) > 1.25 {
                        crossed += 1;
                        break;
                    }
                    if step.terminated {
                        break;
                    }
                }
            }
        }
        crossed
    };
    assert_eq!(crossings(nominal), 0);
    assert!(crossings(ArenaSpec::builtin("env3").unwrap()) > 10);
}

/// The waypoint mode in the office: from the corridor's west end to the north-west room, whose
/// wall stands between them, the heading input points along the corridor to the room's door
/// (x -1.4..-0.6), not at the goal through the wall, and the distance input is the path's length.
#[test]
fn the_waypoint_mode_points_at_the_door_rather_than_through_the_wall() {
    let goal = [-2.0f32, 2.6];
    let mut arena = ArenaSpec::builtin("office").unwrap();
    arena.goals.initial = goal;
    let plain = Env::new(arena.clone(), SimConfig::default()).unwrap();
    let planned = Env::new(arena, SimConfig { waypoints: true, ..SimConfig::default() }).unwrap();
    let (direct, waypoint) = (plain.observation(), planned.observation());
    assert_eq!(direct[..N_BEAMS], waypoint[..N_BEAMS], "the same laser");
    assert_eq!(direct[N_BEAMS + 2..], waypoint[N_BEAMS + 2..]);
    // The goal is 2.6 m north and 0.6 m east: heading 1.34 rad, distance 2.67 m.
    assert!((direct[N_BEAMS] - 1.34).abs() < 0.01, "{}", direct[N_BEAMS]);
    assert!((direct[N_BEAMS + 1] - 2.67).abs() < 0.01, "{}", direct[N_BEAMS + 1]);
    // The waypoint lies ahead along the corridor (east, a little north).
    let heading = waypoint[N_BEAMS];
    assert!((0.0..0.8).contains(&heading), "heading to the waypoint {heading}");
    // The path goes east to the door (x about -1.0), north through it and back west: more than
    // 1.6 + 2.4 + 1.5 m.
    let path = waypoint[N_BEAMS + 1];
    assert!(path > 4.5 && path < 6.5, "path length {path}");
}

/// Driving the waypoint heading alone (turn toward it, else straight) takes the robot from
/// room to room through the doors in the static office (the person removed), without a collision.
#[test]
fn following_the_waypoints_reaches_goals_in_other_rooms() {
    let mut arena = ArenaSpec::builtin("office").unwrap();
    arena.moving.clear();
    let config = SimConfig { waypoints: true, random_first_goal: true, ..SimConfig::default() };
    let mut env = Env::new(arena, config).unwrap();
    env.reset(Some(5));
    let mut goals = 0;
    for _ in 0..3_000 {
        let heading = env.observation()[N_BEAMS];
        // Actions 0..4 turn at 1.5, 0.75, 0, -0.75, -1.5 rad/s.
        let action = if heading > 0.3 {
            0
        } else if heading > 0.05 {
            1
        } else if heading < -0.3 {
            4
        } else if heading < -0.05 {
            3
        } else {
            2
        };
        let step = env.step(action);
        assert!(!step.collision, "collided at {:?} heading for {:?}", env.pose(), env.goal());
        goals += usize::from(step.goal_reached);
        if step.truncated {
            env.reset(None);
        }
    }
    assert!(goals >= 10, "{goals} goals in 3000 steps");
}
