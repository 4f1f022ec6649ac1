//! Generated samples "based on sensor data attributes" (Algorithm 2: `x = [x~, x^]`): the raw
//! part `x~` (laser ranges, heading, goal distance) is drawn, the indirect features `x^` (min
//! range and its index) are computed from it, exactly as the simulator computes them.
//!
//! Two samplers, both seeded (ChaCha8, one stream per chunk of samples, so the samples do not
//! depend on the thread count):
//! - [`Sampling::Uniform`] (the paper's): every range uniform in
//!   [[`COLLISION_RANGE`], `range_max`] (a state with a shorter reading is a collision, which
//!   no policy acts from), heading uniform in (-pi, pi], goal distance uniform in
//!   [[`GOAL_RADIUS`], `max_goal_distance`] (a closer goal is reached and replaced).
//! - [`Sampling::Scenes`]: a random rectangular room (free interior 2-5 m per side, walls
//!   0.15 m thick as the built-in arenas), 0-8 random circles (r 0.03-0.3 m) and boxes (sides
//!   0.05-0.6 m, any angle), a random collision-free robot pose (footprint clear, every reading
//!   at least [`COLLISION_RANGE`]) and a random goal in the room clear of the obstacles. The
//!   scan is cast by `lfrl_sim::Env` itself (its beam angles, laser offset and range cap);
//!   heading and distance follow `Env` (wrapped to (-pi, pi], rounded to 2 d.p. as Python's
//!   `round`). 16 samples share a room.
//!
//! Both round heading, goal distance and min range to 2 d.p. as the simulator does.

use std::f64::consts::{PI, TAU};

use lfrl_rl::ObsSpec;
use lfrl_sim::{
    ArenaSpec, COLLISION_RANGE, Env, GOAL_RADIUS, GoalRule, GoalSpec, Pose, Rewards, Shape, SimConfig, round2,
    wrap_angle,
};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;

use crate::config::Sampling;
use crate::error::Error;

/// Samples drawn from one RNG stream by the uniform sampler.
pub const UNIFORM_CHUNK: usize = 256;
/// Samples that share one random room in [`Sampling::Scenes`].
pub const SCENE_SAMPLES: usize = 16;
/// RNG stream of uniform chunk `c`: `UNIFORM_STREAM + c`.
const UNIFORM_STREAM: u64 = 1 << 40;
/// RNG stream of scene `s`: `SCENE_STREAM + s`.
const SCENE_STREAM: u64 = 2 << 40;
/// Chunks (or scenes) generated between two progress reports.
const CHUNKS_PER_REPORT: usize = 16;
/// Wall thickness of generated rooms, m (as the built-in arenas).
const WALL_THICKNESS: f32 = 0.15;
/// Obstacles keep at least this much room around the scene's start pose, m.
const START_CLEARANCE: f32 = 0.35;
/// Attempts to draw a free pose or goal before falling back to the start pose.
const MAX_TRIES: usize = 64;

/// The observation layout every sampler writes: `ranges[B],heading,goal_distance,min_range,
/// min_range_index`, or the waypoint mode's `ranges[B],waypoint_heading,path_distance,..` (a
/// heading and a distance to where the robot heads, drawn alike), checked against a model's
/// spec. Returns the beam count.
pub fn check_layout(obs: &ObsSpec) -> Result<usize, Error> {
    let beams = obs.beams;
    let layout = format!("ranges[{beams}],heading,goal_distance,min_range,min_range_index");
    let waypoints = format!("ranges[{beams}],waypoint_heading,path_distance,min_range,min_range_index");
    if (obs.layout != layout && obs.layout != waypoints) || obs.n_inputs != (beams + 4) * obs.history || beams == 0 {
        return Err(Error::Samples(format!(
            "the inputs are {:?} ({} values, {} beams); the sample generator writes {layout:?}",
            obs.layout, obs.n_inputs, beams
        )));
    }
    if !(obs.range_max.is_finite() && obs.range_max > COLLISION_RANGE) {
        return Err(Error::Samples(format!(
            "the laser range {} m is not above the collision range {COLLISION_RANGE} m",
            obs.range_max
        )));
    }
    Ok(beams)
}

/// `samples` raw observations `[samples, n_inputs]` for models of spec `obs`, drawn with
/// `sampling` from `seed`. Runs on the current rayon pool; the result does not depend on its
/// size.
pub fn generate_samples(
    obs: &ObsSpec,
    sampling: Sampling,
    samples: usize,
    max_goal_distance: f32,
    seed: u64,
) -> Result<Vec<f32>, Error> {
    generate_samples_in(None, obs, sampling, samples, max_goal_distance, seed, &mut |_| {})
}

/// [`generate_samples`] on `pool` (or the current pool), calling `progress(samples done)` on the
/// calling thread every few thousand samples.
pub(crate) fn generate_samples_in(
    pool: Option<&rayon::ThreadPool>,
    obs: &ObsSpec,
    sampling: Sampling,
    samples: usize,
    max_goal_distance: f32,
    seed: u64,
    progress: &mut dyn FnMut(u64),
) -> Result<Vec<f32>, Error> {
    let beams = check_layout(obs)?;
    let n_inputs = obs.n_inputs;
    if sampling.may_use_states() {
        return Err(Error::Samples(format!(
            "sampling {} takes the inputs' states, which are not generated (fuse draws them{})",
            sampling.name(),
            if sampling == Sampling::Auto { "; auto is resolved by fuse" } else { "" }
        )));
    }
    if sampling == Sampling::Scenes && obs.history > 1 {
        return Err(Error::Samples(format!(
            "scenes are single scans, and the models take a history of {} observations: use uniform samples or \
             the robots' states",
            obs.history
        )));
    }
    if sampling == Sampling::Scenes && (beams != lfrl_sim::N_BEAMS || n_inputs != lfrl_sim::OBS_DIM) {
        return Err(Error::Samples(format!(
            "scenes are cast by the simulator's {}-beam laser; the models take {beams} beams",
            lfrl_sim::N_BEAMS
        )));
    }
    let sim = SimConfig { laser_range: obs.range_max, ..SimConfig::default() };
    let chunk = match sampling {
        Sampling::Uniform => UNIFORM_CHUNK,
        Sampling::Scenes => SCENE_SAMPLES,
        Sampling::Visited | Sampling::Mixed | Sampling::Auto => unreachable!("refused above"),
    };
    let mut out = vec![0.0f32; samples * n_inputs]; // [samples, n_inputs]
    let block = chunk * CHUNKS_PER_REPORT * n_inputs;
    let mut done = 0usize;
    for (b, block_rows) in out.chunks_mut(block).enumerate() {
        let first_chunk = b * CHUNKS_PER_REPORT;
        let rows_in_block = block_rows.len() / n_inputs;
        let run = || {
            block_rows.par_chunks_mut(chunk * n_inputs).enumerate().try_for_each(|(i, rows)| {
                let index = (first_chunk + i) as u64;
                match sampling {
                    Sampling::Uniform => {
                        let mut rng = stream_rng(seed, UNIFORM_STREAM + index);
                        // A history model's row: as many independent observations.
                        for row in rows.chunks_exact_mut(beams + 4) {
                            uniform_sample(&mut rng, beams, obs.range_max, max_goal_distance, row);
                        }
                        Ok(())
                    }
                    Sampling::Scenes => scene_samples(&mut stream_rng(seed, SCENE_STREAM + index), &sim, rows),
                    Sampling::Visited | Sampling::Mixed | Sampling::Auto => unreachable!("refused above"),
                }
            })
        };
        in_pool(pool, run)?;
        done += rows_in_block;
        progress(done as u64);
    }
    Ok(out)
}

/// Run `op` on `pool`, or on the current thread (and pool) without one.
pub(crate) fn in_pool<R: Send>(pool: Option<&rayon::ThreadPool>, op: impl FnOnce() -> R + Send) -> R {
    match pool {
        Some(pool) => pool.install(op),
        None => op(),
    }
}

/// ChaCha8 seeded with `seed`, on stream `stream`.
pub(crate) fn stream_rng(seed: u64, stream: u64) -> ChaCha8Rng {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    rng.set_stream(stream);
    rng
}

/// One uniform sample into `row` (`[beams + 4]`).
fn uniform_sample(rng: &mut ChaCha8Rng, beams: usize, range_max: f32, max_goal_distance: f32, row: &mut [f32]) {
    for range in &mut row[..beams] {
        *range = rng.random_range(COLLISION_RANGE..=range_max);
    }
    let heading = PI - rng.random::<f64>() * TAU; // (-pi, pi]
    let distance = rng.random_range(f64::from(GOAL_RADIUS)..=f64::from(max_goal_distance));
    row[beams] = round2(heading) as f32;
    row[beams + 1] = round2(distance) as f32;
    indirect_features(beams, row);
}

/// The indirect features `x^` from the ranges: min range (2 d.p.) and the index of the first
/// smallest reading, as `Env` computes them.
pub fn indirect_features(beams: usize, row: &mut [f32]) {
    let mut min_index = 0;
    for (index, range) in row[..beams].iter().enumerate() {
        if *range < row[min_index] {
            min_index = index;
        }
    }
    row[beams + 2] = round2(f64::from(row[min_index])) as f32;
    row[beams + 3] = min_index as f32;
}

/// A room's free interior `[-half_width, half_width] x [-half_height, half_height]`, m.
#[derive(Clone, Copy)]
struct Rect {
    half_width: f32,
    half_height: f32,
}

impl Rect {
    fn point(&self, rng: &mut ChaCha8Rng, margin: f32) -> [f32; 2] {
        let hx = (self.half_width - margin).max(0.0);
        let hy = (self.half_height - margin).max(0.0);
        [rng.random_range(-hx..=hx), rng.random_range(-hy..=hy)]
    }
}

/// One random room, its samples written into `rows` (`[n, 28]`, n <= SCENE_SAMPLES).
fn scene_samples(rng: &mut ChaCha8Rng, sim: &SimConfig, rows: &mut [f32]) -> Result<(), Error> {
    // Room and start pose.
    let room = Rect { half_width: rng.random_range(1.0..=2.5), half_height: rng.random_range(1.0..=2.5) };
    let start = room.point(rng, START_CLEARANCE);
    let start_yaw = random_yaw(rng);
    let walls = room_walls(room);

    // Obstacles, each with its bounding circle (centre, radius), clear of the start.
    let mut obstacles = Vec::new();
    let mut bounds: Vec<([f32; 2], f32)> = Vec::new();
    let n_obstacles = rng.random_range(0..=8usize);
    for _ in 0..n_obstacles {
        let circle = rng.random_bool(0.5);
        let (shape, radius) = if circle {
            let radius = rng.random_range(0.03..=0.3f32);
            (Shape::Circle { centre: [0.0; 2], radius }, radius)
        } else {
            let size = [rng.random_range(0.05..=0.6f32), rng.random_range(0.05..=0.6f32)];
            let angle = rng.random_range(0.0..std::f32::consts::PI);
            (Shape::Box { centre: [0.0; 2], size, angle }, 0.5 * size[0].hypot(size[1]))
        };
        for _ in 0..MAX_TRIES {
            let centre = room.point(rng, 0.0);
            if distance(centre, start) > radius + START_CLEARANCE {
                obstacles.push(match shape {
                    Shape::Circle { radius, .. } => Shape::Circle { centre, radius },
                    Shape::Box { size, angle, .. } => Shape::Box { centre, size, angle },
                    other => other,
                });
                bounds.push((centre, radius));
                break;
            }
        }
    }

    // The arena: goals only to pass validation (labels use their own goal per sample).
    let near = |dx: f32| [start[0] + dx, start[1]];
    let arena = ArenaSpec {
        name: "fusion-scene".to_string(),
        description: "a random room for knowledge fusion samples".to_string(),
        step_limit: 1,
        score_requirement: None,
        start: Pose { x: start[0], y: start[1], yaw: start_yaw },
        rewards: Rewards { goal: 0.0, collision: 0.0, proximity: None },
        goals: GoalSpec { initial: near(0.3), rule: GoalRule::List { points: vec![near(0.3), near(-0.3)] } },
        walls,
        obstacles,
        moving: Vec::new(),
    };
    let mut env = Env::new(arena, sim.clone())?;

    // Samples: a free pose, a goal in the room, the simulator's scan.
    let n_inputs = lfrl_sim::OBS_DIM;
    let beams = lfrl_sim::N_BEAMS;
    for row in rows.chunks_exact_mut(n_inputs) {
        let mut pose = Pose { x: start[0], y: start[1], yaw: start_yaw };
        for _ in 0..MAX_TRIES {
            let [x, y] = room.point(rng, 0.0);
            let candidate = Pose { x, y, yaw: random_yaw(rng) };
            env.set_pose(candidate);
            let min_reading = env.observation()[..beams].iter().copied().fold(f32::INFINITY, f32::min);
            if !env.footprint_collides() && min_reading >= COLLISION_RANGE {
                pose = candidate;
                break;
            }
        }
        env.set_pose(pose);
        let mut goal = room.point(rng, 0.0);
        for _ in 0..MAX_TRIES {
            let clear = bounds.iter().all(|&(centre, radius)| distance(goal, centre) > radius);
            if clear && distance(goal, [pose.x, pose.y]) >= GOAL_RADIUS {
                break;
            }
            goal = room.point(rng, 0.0);
        }
        row.copy_from_slice(env.observation());
        (row[beams], row[beams + 1]) = goal_terms(pose, goal);
    }
    Ok(())
}

/// Heading (rad, (-pi, pi]) and distance (m) from `pose` to `goal`, both rounded to 2 d.p., as
/// `Env` computes them (in f64, from the pose's f32 values).
pub fn goal_terms(pose: Pose, goal: [f32; 2]) -> (f32, f32) {
    let (x, y, yaw) = (f64::from(pose.x), f64::from(pose.y), wrap_angle(f64::from(pose.yaw)));
    let dx = f64::from(goal[0]) - x;
    let dy = f64::from(goal[1]) - y;
    (round2(wrap_angle(dy.atan2(dx) - yaw)) as f32, round2(dx.hypot(dy)) as f32)
}

/// Four walls around a free interior, as the built-in square arenas build them.
fn room_walls(room: Rect) -> Vec<Shape> {
    let (w, h, t) = (room.half_width, room.half_height, WALL_THICKNESS);
    let horizontal = [2.0 * (w + t), t];
    let vertical = [t, 2.0 * (h + t)];
    vec![
        Shape::Box { centre: [0.0, h + t / 2.0], size: horizontal, angle: 0.0 },
        Shape::Box { centre: [0.0, -h - t / 2.0], size: horizontal, angle: 0.0 },
        Shape::Box { centre: [w + t / 2.0, 0.0], size: vertical, angle: 0.0 },
        Shape::Box { centre: [-w - t / 2.0, 0.0], size: vertical, angle: 0.0 },
    ]
}

fn random_yaw(rng: &mut ChaCha8Rng) -> f32 {
    (PI - rng.random::<f64>() * TAU) as f32
}

fn distance(a: [f32; 2], b: [f32; 2]) -> f32 {
    (a[0] - b[0]).hypot(a[1] - b[1])
}

#[cfg(test)]
mod tests {
    use super::*;

    fn spec() -> ObsSpec {
        lfrl_rl::obs_spec(&SimConfig::default())
    }

    fn check_domains(samples: &[f32], max_goal_distance: f32) {
        for row in samples.chunks_exact(28) {
            assert!(row[..24].iter().all(|&r| (COLLISION_RANGE..=3.5).contains(&r)), "{row:?}");
            assert!(row[24] > -3.15 && row[24] <= 3.15, "{row:?}");
            assert!(row[25] >= 0.2 - 1e-6 && row[25] <= max_goal_distance + 0.005, "{row:?}");
            let min = row[..24].iter().copied().fold(f32::INFINITY, f32::min);
            assert_eq!(row[26], round2(f64::from(min)) as f32);
            let index = row[27] as usize;
            assert_eq!(row[index], min, "index of the first min");
            assert!(row[..index].iter().all(|&r| r > min));
            for value in [row[24], row[25], row[26]] {
                assert_eq!(f64::from(value), round2(f64::from(value)) as f32 as f64, "2 d.p.: {value}");
            }
        }
    }

    #[test]
    fn uniform_samples_cover_the_sensor_domains() {
        let samples = generate_samples(&spec(), Sampling::Uniform, 3000, 7.0, 1).unwrap();
        assert_eq!(samples.len(), 3000 * 28);
        check_domains(&samples, 7.0);
        let rows: Vec<&[f32]> = samples.chunks_exact(28).collect();
        let mean_range = rows.iter().map(|r| f64::from(r[5])).sum::<f64>() / rows.len() as f64;
        assert!((mean_range - (0.13 + 3.5) / 2.0).abs() < 0.06, "{mean_range}");
        assert!(rows.iter().any(|r| r[24] < -3.0) && rows.iter().any(|r| r[24] > 3.0));
        assert!(rows.iter().any(|r| r[25] > 6.5) && rows.iter().any(|r| r[25] < 0.5));
        let mut index_seen = [false; 24];
        for r in &rows {
            index_seen[r[27] as usize] = true;
        }
        assert!(index_seen.iter().all(|&s| s), "every beam is the min somewhere");
    }

    #[test]
    fn scene_samples_look_like_scans() {
        let samples = generate_samples(&spec(), Sampling::Scenes, 400, 7.0, 2).unwrap();
        check_domains(&samples, 7.0);
        let rows: Vec<&[f32]> = samples.chunks_exact(28).collect();
        // A scan of walls: neighbouring beams are close, unlike independent uniform draws.
        let jump = |r: &&[f32]| (0..23).map(|i| (r[i + 1] - r[i]).abs()).sum::<f32>() / 23.0;
        let scene_jump = rows.iter().map(jump).sum::<f32>() / rows.len() as f32;
        let uniform = generate_samples(&spec(), Sampling::Uniform, 400, 7.0, 2).unwrap();
        let uniform_rows: Vec<&[f32]> = uniform.chunks_exact(28).collect();
        let uniform_jump = uniform_rows.iter().map(jump).sum::<f32>() / uniform_rows.len() as f32;
        assert!(scene_jump < 0.5 * uniform_jump, "scene {scene_jump} vs uniform {uniform_jump}");
        // Goals lie in rooms of at most 5 x 5 m.
        assert!(rows.iter().all(|r| r[25] <= 7.08), "goal distance within the room");
    }

    #[test]
    fn scenes_follow_the_simulator_conventions() {
        // In an empty 3.7 m room (env1's interior) a robot at the centre facing +x sees the
        // walls as the simulator does: the same beams as Env in env1.
        let arena = ArenaSpec::builtin("env1").unwrap();
        let mut env = Env::new(arena, SimConfig::default()).unwrap();
        env.set_pose(Pose { x: 0.3, y: -0.2, yaw: 0.4 });
        let reference = *env.observation();
        // Heading and distance towards a goal: an env1 whose initial goal is that goal.
        for (pose, goal) in [
            (Pose { x: 0.3, y: -0.2, yaw: 0.4 }, [0.6, 0.0]),
            (Pose { x: -1.0, y: 1.2, yaw: -3.0 }, [1.1, -0.9]),
            (Pose { x: 0.6, y: 0.0, yaw: 3.1 }, [-0.6, 0.0]),
            (Pose { x: 1.5, y: 1.5, yaw: -0.001 }, [-1.5, 1.5]),
        ] {
            let mut arena = ArenaSpec::builtin("env1").unwrap();
            arena.goals.initial = goal;
            let mut with_goal = Env::new(arena, SimConfig::default()).unwrap();
            with_goal.set_pose(pose);
            let obs = with_goal.observation();
            assert_eq!(goal_terms(pose, goal), (obs[24], obs[25]), "{pose:?} -> {goal:?}");
        }
        let room = Rect { half_width: 1.85, half_height: 1.85 };
        let walls = room_walls(room);
        let builtin = ArenaSpec::builtin("env1").unwrap().walls;
        // Same free interior (the built-in walls are longer, which a ray from inside never sees).
        for (ours, theirs) in walls.iter().zip(&builtin) {
            let (Shape::Box { centre: a, .. }, Shape::Box { centre: b, .. }) = (ours, theirs) else { panic!() };
            assert!((a[0] - b[0]).abs() < 1e-6 && (a[1] - b[1]).abs() < 1e-6, "{a:?} {b:?}");
        }
        let mut spec = ArenaSpec::builtin("env1").unwrap();
        spec.walls = walls;
        let mut ours = Env::new(spec, SimConfig::default()).unwrap();
        ours.set_pose(Pose { x: 0.3, y: -0.2, yaw: 0.4 });
        // The same scan up to the last bit of the wall positions (1.85 + 0.075 in f32).
        for (a, b) in ours.observation().iter().zip(&reference) {
            assert!((a - b).abs() < 1e-5, "{:?} vs {reference:?}", ours.observation());
        }
    }

    #[test]
    fn samples_do_not_depend_on_the_thread_count() {
        for sampling in [Sampling::Uniform, Sampling::Scenes] {
            let run = |threads| {
                let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
                pool.install(|| generate_samples(&spec(), sampling, 1000, 7.0, 9).unwrap())
            };
            let one = run(1);
            assert_eq!(one, run(2), "{sampling:?}");
            assert_ne!(one, pool_free(sampling, 10), "another seed, other samples");
        }
    }

    fn pool_free(sampling: Sampling, seed: u64) -> Vec<f32> {
        generate_samples(&spec(), sampling, 1000, 7.0, seed).unwrap()
    }

    #[test]
    fn unknown_layouts_are_refused() {
        let mut obs = spec();
        obs.layout = "ranges[24],goal_x,goal_y,min_range,min_range_index".to_string();
        let err = generate_samples(&obs, Sampling::Uniform, 10, 7.0, 0).unwrap_err().to_string();
        assert!(err.contains("goal_x") && err.contains("the sample generator writes"), "{err}");
        let mut obs = spec();
        obs.beams = 36;
        obs.n_inputs = 40;
        obs.layout = "ranges[36],heading,goal_distance,min_range,min_range_index".to_string();
        obs.input_scale = vec![1.0; 40];
        let uniform = generate_samples(&obs, Sampling::Uniform, 10, 7.0, 0).unwrap();
        assert_eq!(uniform.len(), 400, "uniform sampling handles any beam count");
        let err = generate_samples(&obs, Sampling::Scenes, 10, 7.0, 0).unwrap_err().to_string();
        assert!(err.contains("24-beam"), "{err}");
    }

    #[test]
    fn round2_and_wrap_match_the_simulator() {
        assert_eq!(round2(0.125), 0.12);
        assert_eq!(round2(2.675), 2.67);
        assert_eq!(round2(-1.005), -1.0);
        assert_eq!(wrap_angle(PI), PI);
        assert_eq!(wrap_angle(-PI), PI);
    }
}
