//! The messages, as serde structs: Foxglove's schemas (`Time`, `Pose`, `SceneEntity`, ..) and
//! the Plot panel's flat topics (`/q`, `/reward`, `/episode`).
//!
//! Numbers are printed in one of two ways, as the files have always had them (the same seed
//! gives the same bytes):
//! - the messages written every recorded step ([`Q`], [`Reward`], [`FrameTransforms`],
//!   [`LaserScan`], the arena's shapes on [`SceneUpdate`]) and the path around its poses go
//!   through [`write_step`]: a number is printed as Rust's `Display` prints it (the shortest
//!   decimal that reads back, never an exponent, `1` rather than `1.0`), `null` if not finite,
//!   and a [`Raw`] value is copied in as it is;
//! - the others (`/log`, `/episode`, the robot's and the goal's entities, the path's poses)
//!   through [`write_json`], serde_json's own printing (`1.0`, `1e-7`).

use lfrl_sim::Shape;
use serde::{Serialize, Serializer};

/// Height of the walls and obstacles drawn in the 3D panel, m.
const OBSTACLE_HEIGHT: f64 = 0.3;

/// `value` as JSON at the end of `out`, numbers printed as `Display` prints them, [`Raw`] values
/// copied in.
pub fn write_step(out: &mut Vec<u8>, value: &impl Serialize) {
    let mut serializer = serde_json::Serializer::with_formatter(out, DisplayNumbers);
    value.serialize(&mut serializer).expect("a message serializes");
}

/// `value` as JSON at the end of `out`, printed by serde_json.
pub fn write_json(out: &mut Vec<u8>, value: &impl Serialize) {
    serde_json::to_writer(out, value).expect("a message serializes");
}

/// [`write_step`]'s printing: floats as `Display` prints them, byte strings as raw JSON.
struct DisplayNumbers;

impl serde_json::ser::Formatter for DisplayNumbers {
    fn write_f32<W: ?Sized + std::io::Write>(&mut self, writer: &mut W, value: f32) -> std::io::Result<()> {
        match value.to_bits() {
            // The messages' many fixed zeros and ones, without the formatting machinery.
            0 => writer.write_all(b"0"),
            0x3f80_0000 => writer.write_all(b"1"),
            _ => write!(writer, "{value}"),
        }
    }

    fn write_f64<W: ?Sized + std::io::Write>(&mut self, writer: &mut W, value: f64) -> std::io::Result<()> {
        match value.to_bits() {
            0 => writer.write_all(b"0"),
            0x3ff0_0000_0000_0000 => writer.write_all(b"1"),
            _ => write!(writer, "{value}"),
        }
    }

    fn write_byte_array<W: ?Sized + std::io::Write>(&mut self, writer: &mut W, value: &[u8]) -> std::io::Result<()> {
        writer.write_all(value)
    }
}

/// JSON already written (by [`write_json`]), copied into a message as it is; only
/// [`write_step`] knows it (serde_json alone would print an array of bytes).
#[derive(Clone, Copy)]
pub struct Raw<'a>(pub &'a [u8]);

impl Serialize for Raw<'_> {
    fn serialize<S: Serializer>(&self, serializer: S) -> Result<S::Ok, S::Error> {
        serializer.serialize_bytes(self.0)
    }
}

/// Foxglove `Time`: seconds and nanoseconds since the Unix epoch.
#[derive(Serialize, Clone, Copy)]
pub struct Time {
    pub sec: u64,
    pub nsec: u64,
}

impl Time {
    /// `time_ns` (ns since the Unix epoch) as a `Time`.
    pub fn from_ns(time_ns: u64) -> Time {
        Time { sec: time_ns / 1_000_000_000, nsec: time_ns % 1_000_000_000 }
    }

    /// Zero: an entity's lifetime that lasts until it is replaced.
    pub const FOREVER: Time = Time { sec: 0, nsec: 0 };
}

#[derive(Serialize, Clone, Copy)]
pub struct Vector3<T> {
    pub x: T,
    pub y: T,
    pub z: T,
}

#[derive(Serialize, Clone, Copy)]
pub struct Quaternion<T> {
    pub x: T,
    pub y: T,
    pub z: T,
    pub w: T,
}

#[derive(Serialize, Clone, Copy)]
pub struct Pose<T> {
    pub position: Vector3<T>,
    pub orientation: Quaternion<T>,
}

/// (z, w) of a rotation by `yaw` about +z (x and y are 0).
pub fn yaw_quaternion(yaw: f64) -> (f64, f64) {
    ((yaw / 2.0).sin(), (yaw / 2.0).cos())
}

impl Pose<f32> {
    /// At (x, y, z) turned by `yaw` about +z, at f32 precision (the simulator's).
    pub fn yawed(x: f64, y: f64, z: f64, yaw: f64) -> Pose<f32> {
        let (qz, qw) = yaw_quaternion(yaw);
        Pose {
            position: Vector3 { x: x as f32, y: y as f32, z: z as f32 },
            orientation: Quaternion { x: 0.0, y: 0.0, z: qz as f32, w: qw as f32 },
        }
    }
}

impl Pose<f64> {
    /// At (x, y, z) turned by `yaw` about +z.
    pub fn yawed(x: f64, y: f64, z: f64, yaw: f64) -> Pose<f64> {
        let (qz, qw) = yaw_quaternion(yaw);
        Pose { position: Vector3 { x, y, z }, orientation: Quaternion { x: 0.0, y: 0.0, z: qz, w: qw } }
    }
}

#[derive(Serialize, Clone, Copy)]
pub struct Color<T> {
    pub r: T,
    pub g: T,
    pub b: T,
    pub a: T,
}

/// `/q`: the Q-values the action was chosen on (left out for a random or played action, or
/// where not finite: the viewers read one type a field, so never `null`).
#[derive(Serialize)]
pub struct Q {
    #[serde(skip_serializing_if = "Option::is_none")]
    pub q0: Option<f32>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub q1: Option<f32>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub q2: Option<f32>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub q3: Option<f32>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub q4: Option<f32>,
    pub action: usize,
    pub epsilon: f32,
    /// 1 for the greedy action, 0 for an exploration.
    pub greedy: u8,
    /// The training run's env step: the global step this step took (a training episode), or
    /// the steps the evaluated model had trained (the final evaluation); absent in `rollout`
    /// and `eval` files.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub env_steps: Option<u64>,
}

/// `/reward`: a step's reward, the episode's return so far, the goal's distance and heading.
#[derive(Serialize)]
pub struct Reward {
    pub reward: f32,
    #[serde(rename = "return")]
    pub episodic_return: f64,
    pub distance: f32,
    pub heading: f32,
    pub step: u32,
    /// As [`Q::env_steps`].
    #[serde(skip_serializing_if = "Option::is_none")]
    pub env_steps: Option<u64>,
}

/// `/episode` at an episode's end, as the log writes it (rollout, eval).
#[derive(Serialize)]
pub struct EpisodeEnd<'a> {
    pub episode: u64,
    #[serde(rename = "return")]
    pub episodic_return: f64,
    pub length: usize,
    pub goals: u32,
    pub outcome: &'a str,
    /// 1 collision, 2 truncated, 3 goal, 0 stopped.
    pub outcome_code: u8,
    /// As [`Q::env_steps`] (a training file's final evaluation).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub env_steps: Option<u64>,
}

/// `foxglove.Log`.
#[derive(Serialize)]
pub struct Log<'a> {
    pub timestamp: Time,
    /// 2 info, 3 warning.
    pub level: u8,
    pub message: &'a str,
    pub name: &'static str,
    pub file: &'static str,
    pub line: u32,
}

/// `foxglove.FrameTransforms`.
#[derive(Serialize)]
pub struct FrameTransforms {
    pub transforms: [FrameTransform; 2],
}

/// `foxglove.FrameTransform`.
#[derive(Serialize)]
pub struct FrameTransform {
    pub timestamp: Time,
    pub parent_frame_id: &'static str,
    pub child_frame_id: &'static str,
    pub translation: Vector3<f32>,
    pub rotation: Quaternion<f64>,
}

/// `foxglove.LaserScan`.
#[derive(Serialize)]
pub struct LaserScan<'a> {
    pub timestamp: Time,
    pub frame_id: &'static str,
    pub pose: Pose<f32>,
    pub start_angle: f64,
    pub end_angle: f64,
    pub ranges: &'a [f32],
    pub intensities: [f32; 0],
}

/// `foxglove.PosesInFrame`: the path so far, its poses already written.
#[derive(Serialize)]
pub struct PosesInFrame<'a> {
    pub timestamp: Time,
    pub frame_id: &'static str,
    /// A JSON array of `Pose`s.
    pub poses: Raw<'a>,
}

/// `foxglove.SceneUpdate` without deletions, its entities already written.
#[derive(Serialize)]
pub struct SceneUpdate<'a> {
    pub deletions: [u8; 0],
    /// A JSON array of `SceneEntity`s.
    pub entities: Raw<'a>,
}

/// An entity's id: `wall/I`, `obstacle/I`, `moving/GROUP/I`, or a name.
#[derive(Clone, Copy)]
pub enum EntityId {
    Wall(usize),
    Obstacle(usize),
    Moving(usize, usize),
    Named(&'static str),
}

impl Serialize for EntityId {
    fn serialize<S: Serializer>(&self, serializer: S) -> Result<S::Ok, S::Error> {
        match self {
            EntityId::Wall(i) => serializer.collect_str(&format_args!("wall/{i}")),
            EntityId::Obstacle(i) => serializer.collect_str(&format_args!("obstacle/{i}")),
            EntityId::Moving(group, i) => serializer.collect_str(&format_args!("moving/{group}/{i}")),
            EntityId::Named(name) => serializer.serialize_str(name),
        }
    }
}

/// `foxglove.SceneEntity`, living until replaced, with the primitives the arena uses.
#[derive(Serialize)]
pub struct SceneEntity<'a, T: Serialize> {
    pub timestamp: Time,
    pub frame_id: &'static str,
    pub id: EntityId,
    pub lifetime: Time,
    pub frame_locked: bool,
    pub metadata: [u8; 0],
    pub arrows: &'a [ArrowPrimitive],
    pub cubes: &'a [CubePrimitive],
    pub spheres: [u8; 0],
    pub cylinders: &'a [CylinderPrimitive<T>],
    pub lines: &'a [LinePrimitive<'a>],
    pub triangles: [u8; 0],
    pub texts: [u8; 0],
    pub models: [u8; 0],
}

impl<'a, T: Serialize> SceneEntity<'a, T> {
    /// An entity of no primitives yet, stamped `timestamp`, in `frame_id`.
    pub fn new(timestamp: Time, frame_id: &'static str, id: EntityId) -> SceneEntity<'a, T> {
        SceneEntity {
            timestamp,
            frame_id,
            id,
            lifetime: Time::FOREVER,
            frame_locked: false,
            metadata: [],
            arrows: &[],
            cubes: &[],
            spheres: [],
            cylinders: &[],
            lines: &[],
            triangles: [],
            texts: [],
            models: [],
        }
    }
}

/// `foxglove.ArrowPrimitive`.
#[derive(Serialize)]
pub struct ArrowPrimitive {
    pub pose: Pose<f64>,
    pub shaft_length: f64,
    pub shaft_diameter: f64,
    pub head_length: f64,
    pub head_diameter: f64,
    pub color: Color<f64>,
}

/// `foxglove.CubePrimitive`.
#[derive(Serialize)]
pub struct CubePrimitive {
    pub pose: Pose<f32>,
    pub size: Vector3<f32>,
    pub color: Color<f32>,
}

/// `foxglove.CylinderPrimitive`.
#[derive(Serialize)]
pub struct CylinderPrimitive<T> {
    pub pose: Pose<T>,
    pub size: Vector3<T>,
    pub bottom_scale: T,
    pub top_scale: T,
    pub color: Color<T>,
}

/// `foxglove.LinePrimitive` of type 0 (a line strip) drawing a polygon's outline at the floor
/// and at [`OBSTACLE_HEIGHT`]: its points are the outline twice, its indices two closed rings.
#[derive(Serialize)]
pub struct LinePrimitive<'a> {
    #[serde(rename = "type")]
    pub kind: u8,
    pub pose: Pose<f32>,
    pub thickness: f32,
    pub scale_invariant: bool,
    pub points: PrismPoints<'a>,
    pub color: Color<f32>,
    pub colors: [u8; 0],
    pub indices: RingIndices,
}

/// A polygon's points at the floor, then at [`OBSTACLE_HEIGHT`].
pub struct PrismPoints<'a>(pub &'a [[f32; 2]]);

impl Serialize for PrismPoints<'_> {
    fn serialize<S: Serializer>(&self, serializer: S) -> Result<S::Ok, S::Error> {
        let level = |z: f32| self.0.iter().map(move |&[x, y]| Vector3 { x, y, z });
        serializer.collect_seq(level(0.0).chain(level(OBSTACLE_HEIGHT as f32)))
    }
}

/// Indices of two closed rings of `n` points each: 0..n-1, 0, then n..2n-1, n.
pub struct RingIndices(pub usize);

impl Serialize for RingIndices {
    fn serialize<S: Serializer>(&self, serializer: S) -> Result<S::Ok, S::Error> {
        let n = self.0;
        serializer.collect_seq([0, n].into_iter().flat_map(|offset| (0..=n).map(move |i| offset + i % n.max(1))))
    }
}

/// Writes an arena shape as a `SceneEntity` in the `world` frame, stamped `timestamp`, with
/// [`write_step`] at the end of `out`: circles as cylinders, boxes and segments as cubes,
/// polygons as prisms' outlines (line loops).
pub fn write_shape_entity(out: &mut Vec<u8>, timestamp: Time, id: EntityId, shape: &Shape, color: Color<f32>) {
    let (height, centre_z) = (OBSTACLE_HEIGHT as f32, OBSTACLE_HEIGHT / 2.0);
    let (mut cube, mut cylinder, mut line) = (None, None, None);
    match shape {
        Shape::Box { centre: [x, y], size: [sx, sy], angle } => {
            let pose = Pose::<f32>::yawed(f64::from(*x), f64::from(*y), centre_z, f64::from(*angle));
            cube = Some(CubePrimitive { pose, size: Vector3 { x: *sx, y: *sy, z: height }, color });
        }
        Shape::Segment { from: [x0, y0], to: [x1, y1], thickness } => {
            let (dx, dy) = (f64::from(x1 - x0), f64::from(y1 - y0));
            let centre = [f64::from(x0 + x1) / 2.0, f64::from(y0 + y1) / 2.0];
            let pose = Pose::<f32>::yawed(centre[0], centre[1], centre_z, dy.atan2(dx));
            let size = Vector3 { x: dx.hypot(dy) as f32, y: *thickness, z: height };
            cube = Some(CubePrimitive { pose, size, color });
        }
        Shape::Circle { centre: [x, y], radius } => {
            let d = (2.0 * f64::from(*radius)) as f32;
            cylinder = Some(CylinderPrimitive {
                pose: Pose::<f32>::yawed(f64::from(*x), f64::from(*y), centre_z, 0.0),
                size: Vector3 { x: d, y: d, z: height },
                bottom_scale: 1.0,
                top_scale: 1.0,
                color,
            });
        }
        Shape::Polygon { points } => {
            line = Some(LinePrimitive {
                kind: 0,
                pose: Pose::<f32>::yawed(0.0, 0.0, 0.0, 0.0),
                thickness: 0.02,
                scale_invariant: false,
                points: PrismPoints(points),
                color,
                colors: [],
                indices: RingIndices(points.len()),
            });
        }
    }
    let entity = SceneEntity {
        cubes: cube.as_slice(),
        cylinders: cylinder.as_slice(),
        lines: line.as_slice(),
        ..SceneEntity::new(timestamp, "world", id)
    };
    write_step(out, &entity);
}
