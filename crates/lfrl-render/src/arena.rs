//! An arena seen from above: walls, static obstacles, moving obstacles with the paths their
//! centres follow, the goals (a list of spots or a grid region), a 1 m scale bar and a legend;
//! then either the arena's own start (the start pose, the first goal, the laser's reach from
//! the start, moving obstacles at `t = 0`) or a live [`Frame`] of an episode (the robot, its 24
//! beams, the current goal, moving obstacles where they are now).

use lfrl_sim::{
    ArenaSpec, Env, GOAL_RADIUS, GoalRule, LASER_OFFSET_X, Motion, N_BEAMS, Pose, ROBOT_RADIUS, Shape, beam_angle,
};
use plotters::coord::Shift;
use plotters::coord::types::RangedCoordf64;
use plotters::prelude::*;

use crate::style::{BLUE, GREEN, HEADLINE_SIZE, LABEL_SIZE, LEGEND_SIZE, MARGIN, NOTE_SIZE, ORANGE, RED, text};
use crate::{Error, drawing, register_fonts};

/// Picture size, pixels: the map on the left, the legend on the right.
const WIDTH: u32 = 1040;
const HEIGHT: u32 = 840;
/// Height of the title band, pixels.
const TITLE_HEIGHT: u32 = 70;
/// Width of the legend panel, pixels.
const LEGEND_WIDTH: u32 = 270;

const WALL: RGBColor = RGBColor(55, 55, 55);
const OBSTACLE: RGBColor = RGBColor(150, 150, 150);

/// The picture of one arena; `laser_range` is the reach drawn around the start (or the cap of
/// a frame's beams), m.
pub struct ArenaPicture<'a> {
    /// The arena drawn.
    pub arena: &'a ArenaSpec,
    /// The laser's range cap, m ([`lfrl_sim::SimConfig::laser_range`]).
    pub laser_range: f64,
    /// An episode's state drawn on the arena instead of its start; `None`: the arena as its
    /// file describes it.
    pub frame: Option<Frame>,
}

/// An episode's state, as a picture shows it: where the robot is, what its laser sees, the
/// goal it is after and where the moving obstacles are.
#[derive(Clone, Debug, PartialEq)]
pub struct Frame {
    /// The robot's pose (`base_footprint`), m and rad.
    pub pose: Pose,
    /// The 24 laser ranges (the observation's first values), m.
    pub ranges: [f32; N_BEAMS],
    /// The current goal, m.
    pub goal: [f32; 2],
    /// The moving obstacles' shapes now, in arena order ([`Env::moving_shapes`]).
    pub moving: Vec<Shape>,
    /// Steps since the episode's reset.
    pub steps: u32,
}

impl Frame {
    /// `env`'s state now.
    pub fn of(env: &Env) -> Frame {
        let mut ranges = [0.0; N_BEAMS];
        ranges.copy_from_slice(&env.observation()[..N_BEAMS]);
        Frame { pose: env.pose(), ranges, goal: env.goal(), moving: env.moving_shapes(), steps: env.episode_steps() }
    }
}

type Point = (f64, f64);

impl<'a> ArenaPicture<'a> {
    /// `env`'s arena with its state now ([`Frame::of`]), beams capped at its laser range.
    pub fn live(env: &'a Env) -> ArenaPicture<'a> {
        ArenaPicture {
            arena: env.arena(),
            laser_range: f64::from(env.config().laser_range),
            frame: Some(Frame::of(env)),
        }
    }

    /// Width and height, pixels.
    pub fn size(&self) -> (u32, u32) {
        (WIDTH, HEIGHT)
    }

    /// The picture as 8-bit RGB pixels, row by row from the top (`height * width * 3` bytes),
    /// drawn with plotters' bitmap backend (what the CLI encodes as PNG).
    pub fn rgb(&self) -> Result<Vec<u8>, Error> {
        let (width, height) = self.size();
        let mut rgb = vec![0u8; width as usize * height as usize * 3];
        {
            let root = BitMapBackend::with_buffer(&mut rgb, (width, height)).into_drawing_area();
            self.draw(&root)?;
            root.present().map_err(drawing)?;
        }
        Ok(rgb)
    }

    /// Draws the picture onto `root`, which covers the whole of it ([`size`](Self::size)).
    pub fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> Result<(), Error> {
        register_fonts();
        let arena = self.arena;
        root.fill(&WHITE).map_err(drawing)?;
        let (title, body) = root.split_vertically(TITLE_HEIGHT);
        title.draw(&Text::new(format!("Arena {}", arena.name), (MARGIN, 10), text(HEADLINE_SIZE))).map_err(drawing)?;
        let subtitle = match &self.frame {
            None => origin(&arena.description),
            Some(frame) => format!("{}, step {}", origin(&arena.description), frame.steps),
        };
        title.draw(&Text::new(subtitle, (MARGIN, 44), text(LEGEND_SIZE))).map_err(drawing)?;
        let (map, legend) = body.split_horizontally(WIDTH - LEGEND_WIDTH);

        // The view: the walls' bounding box and a margin, square.
        let (min, max) = view_box(arena);
        // Plot area = map width - 20 - 60 by map height - 20 - 50, square by construction below (so
        // these are the map's own, not the style's chart margins).
        let mut chart = ChartBuilder::on(&map)
            .margin(10)
            .margin_right(20)
            .x_label_area_size(50)
            .y_label_area_size(60)
            .build_cartesian_2d(min.0..max.0, min.1..max.1)
            .map_err(drawing)?;
        let mut mesh = chart.configure_mesh();
        mesh.x_desc("x, m").y_desc("y, m");
        crate::style::mesh(&mut mesh).draw().map_err(drawing)?;

        // Goal region (grid rule) under everything else.
        draw_goal_region(&mut chart, &arena.goals.rule)?;

        let start = Pose { x: arena.start.x, y: arena.start.y, yaw: arena.start.yaw };
        let reach_hidden = match &self.frame {
            None => {
                // Laser reach around the start, clipped to the view.
                let reach = clip_runs(&circle_points(pt([start.x, start.y]), self.laser_range, 720, true), min, max);
                for run in &reach {
                    chart
                        .draw_series(std::iter::once(PathElement::new(run.clone(), ORANGE.stroke_width(2))))
                        .map_err(drawing)?;
                }
                draw_static(&mut chart, arena)?;
                // Moving obstacles: paths first, then the shapes at t = 0.
                draw_moving(&mut chart, arena, &[])?;
                draw_goal(&mut chart, arena.goals.initial)?;
                draw_robot(&mut chart, start)?;
                reach.is_empty()
            }
            Some(frame) => {
                draw_static(&mut chart, arena)?;
                draw_moving(&mut chart, arena, &frame.moving)?;
                draw_scan(&mut chart, frame, self.laser_range)?;
                draw_goal(&mut chart, frame.goal)?;
                draw_robot(&mut chart, frame.pose)?;
                false
            }
        };

        // Scale bar: 1 m in the lower left corner of the margin.
        draw_scale_bar(&mut chart, min, max)?;

        self.draw_legend(&legend, reach_hidden)
    }
}

/// The map's chart: metres on both axes.
type Map<'a, DB> = ChartContext<'a, DB, Cartesian2d<RangedCoordf64, RangedCoordf64>>;

/// The goal region of a grid rule (its cells, the exclusions cut out), or a list rule's goals.
fn draw_goal_region<DB: DrawingBackend>(chart: &mut Map<DB>, rule: &GoalRule) -> Result<(), Error> {
    match rule {
        GoalRule::Grid(grid) => {
            let (lo, hi) = (f64::from(grid.min), f64::from(grid.max));
            chart
                .draw_series(std::iter::once(Rectangle::new([(lo, lo), (hi, hi)], RED.mix(0.07).filled())))
                .map_err(drawing)?;
            let half = f64::from(grid.exclusion_half_size);
            for c in &grid.exclusion_centres {
                let (cx, cy) = (f64::from(c[0]), f64::from(c[1]));
                let a = ((cx - half).max(lo), (cy - half).max(lo));
                let b = ((cx + half).min(hi), (cy + half).min(hi));
                if a.0 < b.0 && a.1 < b.1 {
                    chart.draw_series(std::iter::once(Rectangle::new([a, b], WHITE.filled()))).map_err(drawing)?;
                }
            }
            let dots = grid_points(grid);
            if dots.len() <= 4000 {
                chart
                    .draw_series(dots.into_iter().map(|p| Circle::new(p, 1, RED.mix(0.45).filled())))
                    .map_err(drawing)?;
            }
            chart
                .draw_series(std::iter::once(Rectangle::new([(lo, lo), (hi, hi)], RED.mix(0.6).stroke_width(1))))
                .map_err(drawing)?;
        }
        GoalRule::List { points } => {
            chart.draw_series(points.iter().map(|p| Cross::new(pt(*p), 7, RED.stroke_width(3)))).map_err(drawing)?;
        }
    }
    Ok(())
}

/// Moving obstacles: every shape's path (and a rotation's pivot), then the shapes: `now`, or at
/// t = 0 when it is empty.
fn draw_moving<DB: DrawingBackend>(chart: &mut Map<DB>, arena: &ArenaSpec, now: &[Shape]) -> Result<(), Error> {
    for group in &arena.moving {
        for shape in &group.shapes {
            // One element a segment: the bitmap backend loses wide polylines that turn back
            // on themselves (an out-and-back patrol).
            let path = centre_path(&group.motion, centre(shape));
            chart
                .draw_series(path.windows(2).map(|w| PathElement::new(w.to_vec(), BLUE.mix(0.6).stroke_width(2))))
                .map_err(drawing)?;
        }
        // The pivot, unless the start pose would hide it.
        if let Motion::Rotation { pivot, .. } = &group.motion
            && distance(pt(*pivot), pt([arena.start.x, arena.start.y])) > 0.35
        {
            chart.draw_series(std::iter::once(Cross::new(pt(*pivot), 5, BLUE.stroke_width(2)))).map_err(drawing)?;
        }
    }
    let at_start: Vec<&Shape> = arena.moving.iter().flat_map(|group| &group.shapes).collect();
    let shapes: Vec<&Shape> = if now.is_empty() { at_start } else { now.iter().collect() };
    for shape in shapes {
        let outline = outline(shape);
        chart.draw_series(std::iter::once(Polygon::new(outline.clone(), BLUE.mix(0.75).filled()))).map_err(drawing)?;
        chart.draw_series(std::iter::once(PathElement::new(closed(outline), BLUE))).map_err(drawing)?;
    }
    Ok(())
}

/// The walls, then the static obstacles.
fn draw_static<DB: DrawingBackend>(chart: &mut Map<DB>, arena: &ArenaSpec) -> Result<(), Error> {
    for (shapes, colour) in [(&arena.walls, WALL), (&arena.obstacles, OBSTACLE)] {
        for shape in shapes.iter() {
            let outline = outline(shape);
            chart.draw_series(std::iter::once(Polygon::new(outline.clone(), colour.filled()))).map_err(drawing)?;
            chart.draw_series(std::iter::once(PathElement::new(closed(outline), colour))).map_err(drawing)?;
        }
    }
    Ok(())
}

/// A goal: its disc of [`GOAL_RADIUS`], outlined, and a dot at its centre.
fn draw_goal<DB: DrawingBackend>(chart: &mut Map<DB>, goal: [f32; 2]) -> Result<(), Error> {
    let goal = pt(goal);
    chart
        .draw_series(std::iter::once(Polygon::new(
            circle_points(goal, f64::from(GOAL_RADIUS), 64, false),
            RED.mix(0.25).filled(),
        )))
        .map_err(drawing)?;
    chart
        .draw_series(std::iter::once(PathElement::new(
            circle_points(goal, f64::from(GOAL_RADIUS), 64, true),
            RED.stroke_width(2),
        )))
        .map_err(drawing)?;
    chart.draw_series(std::iter::once(Circle::new(goal, 4, RED.filled()))).map_err(drawing)?;
    Ok(())
}

/// The robot at `pose`: its disc and its heading.
fn draw_robot<DB: DrawingBackend>(chart: &mut Map<DB>, pose: Pose) -> Result<(), Error> {
    let centre = pt([pose.x, pose.y]);
    let robot = circle_points(centre, f64::from(ROBOT_RADIUS), 48, false);
    chart.draw_series(std::iter::once(Polygon::new(robot.clone(), GREEN.mix(0.5).filled()))).map_err(drawing)?;
    chart.draw_series(std::iter::once(PathElement::new(closed(robot), GREEN.stroke_width(2)))).map_err(drawing)?;
    let yaw = f64::from(pose.yaw);
    let (dx, dy) = (yaw.cos(), yaw.sin());
    let tip = (centre.0 + 0.32 * dx, centre.1 + 0.32 * dy);
    let back = (centre.0 + 0.2 * dx, centre.1 + 0.2 * dy);
    let side = (-dy * 0.06, dx * 0.06);
    chart.draw_series(std::iter::once(PathElement::new(vec![centre, back], GREEN.stroke_width(3)))).map_err(drawing)?;
    chart
        .draw_series(std::iter::once(Polygon::new(
            vec![tip, (back.0 + side.0, back.1 + side.1), (back.0 - side.0, back.1 - side.1)],
            GREEN.filled(),
        )))
        .map_err(drawing)?;
    Ok(())
}

/// A frame's 24 beams from the laser (`LASER_OFFSET_X` along the heading), each to its range,
/// with a dot where it hit something (a range below `laser_range`).
fn draw_scan<DB: DrawingBackend>(chart: &mut Map<DB>, frame: &Frame, laser_range: f64) -> Result<(), Error> {
    let yaw = f64::from(frame.pose.yaw);
    let offset = f64::from(LASER_OFFSET_X);
    let laser = (f64::from(frame.pose.x) + offset * yaw.cos(), f64::from(frame.pose.y) + offset * yaw.sin());
    let ends: Vec<(Point, bool)> = frame
        .ranges
        .iter()
        .enumerate()
        .map(|(index, &range)| {
            let angle = yaw + beam_angle(index);
            let range = f64::from(range);
            ((laser.0 + range * angle.cos(), laser.1 + range * angle.sin()), range < laser_range - 1e-3)
        })
        .collect();
    chart
        .draw_series(ends.iter().map(|&(end, _)| PathElement::new(vec![laser, end], ORANGE.mix(0.8).stroke_width(1))))
        .map_err(drawing)?;
    chart
        .draw_series(ends.iter().filter(|(_, hit)| *hit).map(|&(end, _)| Circle::new(end, 3, ORANGE.filled())))
        .map_err(drawing)?;
    Ok(())
}

/// A 1 m scale bar in the lower left corner of the view `min`..`max`.
fn draw_scale_bar<DB: DrawingBackend>(chart: &mut Map<DB>, min: Point, max: Point) -> Result<(), Error> {
    let side_len = max.0 - min.0;
    let bar_y = min.1 + 0.035 * side_len;
    let bar_x = min.0 + 0.03 * side_len;
    let bar = vec![(bar_x, bar_y), (bar_x + 1.0, bar_y)];
    chart.draw_series(std::iter::once(PathElement::new(bar, BLACK.stroke_width(4)))).map_err(drawing)?;
    for x in [bar_x, bar_x + 1.0] {
        let tick = vec![(x, bar_y - 0.008 * side_len), (x, bar_y + 0.008 * side_len)];
        chart.draw_series(std::iter::once(PathElement::new(tick, BLACK.stroke_width(2)))).map_err(drawing)?;
    }
    let label_style = text(LEGEND_SIZE).pos(plotters::style::text_anchor::Pos::new(
        plotters::style::text_anchor::HPos::Center,
        plotters::style::text_anchor::VPos::Bottom,
    ));
    chart
        .draw_series(std::iter::once(Text::new("1 m", (bar_x + 0.5, bar_y + 0.012 * side_len), label_style)))
        .map_err(drawing)?;
    Ok(())
}

impl ArenaPicture<'_> {
    /// The legend panel: one swatch and label per element, then the arena's numbers.
    /// `reach_hidden`: the laser's reach circle lies wholly outside the view.
    fn draw_legend<DB: DrawingBackend>(&self, area: &DrawingArea<DB, Shift>, reach_hidden: bool) -> Result<(), Error> {
        let arena = self.arena;
        let live = self.frame.is_some();
        let x = 10;
        let mut y = 20;
        let row = 34;
        let label = |area: &DrawingArea<DB, Shift>, s: &str, y: i32| {
            area.draw(&Text::new(s.to_string(), (x + 46, y - 9), text(LEGEND_SIZE))).map_err(drawing)
        };
        let swatch = |area: &DrawingArea<DB, Shift>, colour: RGBAColor, y: i32| {
            area.draw(&Rectangle::new([(x, y - 9), (x + 34, y + 9)], colour.filled())).map_err(drawing)
        };
        swatch(area, WALL.to_rgba(), y)?;
        label(area, "wall", y)?;
        y += row;
        if !arena.obstacles.is_empty() {
            swatch(area, OBSTACLE.to_rgba(), y)?;
            label(area, "static obstacle", y)?;
            y += row;
        }
        if !arena.moving.is_empty() {
            swatch(area, BLUE.mix(0.75), y)?;
            label(area, if live { "moving obstacle, now" } else { "moving obstacle, t = 0" }, y)?;
            y += row;
            area.draw(&PathElement::new(vec![(x, y), (x + 34, y)], BLUE.mix(0.6).stroke_width(2))).map_err(drawing)?;
            label(area, "its centre's path", y)?;
            y += row;
        }
        area.draw(&Circle::new((x + 17, y), 9, GREEN.mix(0.5).filled())).map_err(drawing)?;
        area.draw(&PathElement::new(vec![(x + 17, y), (x + 34, y)], GREEN.stroke_width(3))).map_err(drawing)?;
        label(area, if live { "robot" } else { "start pose" }, y)?;
        y += row;
        area.draw(&Circle::new((x + 17, y), 9, RED.mix(0.25).filled())).map_err(drawing)?;
        area.draw(&Circle::new((x + 17, y), 9, RED.stroke_width(2))).map_err(drawing)?;
        label(area, if live { "goal (0.2 m)" } else { "first goal (0.2 m)" }, y)?;
        y += row;
        match &arena.goals.rule {
            GoalRule::Grid(grid) => {
                area.draw(&Rectangle::new([(x, y - 9), (x + 34, y + 9)], RED.mix(0.07).filled())).map_err(drawing)?;
                area.draw(&Rectangle::new([(x, y - 9), (x + 34, y + 9)], RED.mix(0.6))).map_err(drawing)?;
                for dx in [6, 17, 28] {
                    area.draw(&Circle::new((x + dx, y), 1, RED.mix(0.45).filled())).map_err(drawing)?;
                }
                label(area, &format!("goal grid ({} m)", trim(grid.spacing)), y)?;
                y += row;
            }
            GoalRule::List { points } => {
                area.draw(&Cross::new((x + 17, y), 7, RED.stroke_width(3))).map_err(drawing)?;
                label(area, &format!("goal spots ({})", points.len()), y)?;
                y += row;
            }
        }
        area.draw(&PathElement::new(vec![(x, y), (x + 34, y)], ORANGE.stroke_width(2))).map_err(drawing)?;
        let laser = if live { "laser scan" } else { "laser reach" };
        label(area, &format!("{laser} ({} m)", trim(self.laser_range as f32)), y)?;
        if reach_hidden {
            y += 22;
            area.draw(&Text::new("beyond the view: it covers all", (x + 46, y - 9), text(NOTE_SIZE)))
                .map_err(drawing)?;
        }
        y += row + 20;
        draw_facts(area, arena, x, y)
    }
}

/// The arena's numbers under the legend, from (`x`, `y`).
fn draw_facts<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    arena: &ArenaSpec,
    x: i32,
    mut y: i32,
) -> Result<(), Error> {
    let requirement = arena.score_requirement.map_or("none".to_string(), |r| format!("{r:.0}"));
    let mut facts = vec![
        format!("step limit: {}", arena.step_limit),
        format!("score requirement: {requirement}"),
        format!("goal reward: {}", trim(arena.rewards.goal)),
        format!("collision reward: {}", trim(arena.rewards.collision)),
    ];
    if let Some(p) = &arena.rewards.proximity {
        facts.push(format!("{} a step within {} m", trim(p.value), trim(p.distance)));
    }
    for fact in facts {
        area.draw(&Text::new(fact, (x, y), text(LABEL_SIZE))).map_err(drawing)?;
        y += 24;
    }
    Ok(())
}

/// The description's opening words, up to its first colon, bracket or full stop
/// ("ROBOTIS TurtleBot3 DQN stage 4", "Test-Env-2").
fn origin(description: &str) -> String {
    let end = description.find([':', '(', '.']).unwrap_or(description.len());
    let words = description[..end].trim();
    if words.chars().count() <= 100 { words.to_string() } else { words.chars().take(99).collect::<String>() + "…" }
}

/// A number without trailing zeros (`0.1`, `200`, `-5`).
fn trim(value: f32) -> String {
    let s = format!("{value:.3}");
    s.trim_end_matches('0').trim_end_matches('.').to_string()
}

fn pt(p: [f32; 2]) -> Point {
    (f64::from(p[0]), f64::from(p[1]))
}

/// The square view: the walls' bounding box centred, with a 12% margin on every side.
fn view_box(arena: &ArenaSpec) -> (Point, Point) {
    let mut lo = (f64::INFINITY, f64::INFINITY);
    let mut hi = (f64::NEG_INFINITY, f64::NEG_INFINITY);
    for shape in &arena.walls {
        for (x, y) in outline(shape) {
            lo = (lo.0.min(x), lo.1.min(y));
            hi = (hi.0.max(x), hi.1.max(y));
        }
    }
    let side = (hi.0 - lo.0).max(hi.1 - lo.1) * 1.24;
    let centre = ((lo.0 + hi.0) / 2.0, (lo.1 + hi.1) / 2.0);
    ((centre.0 - side / 2.0, centre.1 - side / 2.0), (centre.0 + side / 2.0, centre.1 + side / 2.0))
}

/// `n` points on a circle (`closed`: the first repeated at the end).
fn circle_points(centre: Point, radius: f64, n: usize, closed: bool) -> Vec<Point> {
    let count = if closed { n + 1 } else { n };
    (0..count)
        .map(|i| {
            let angle = std::f64::consts::TAU * i as f64 / n as f64;
            (centre.0 + radius * angle.cos(), centre.1 + radius * angle.sin())
        })
        .collect()
}

/// The polyline's runs of consecutive points inside the box `[min, max]`.
fn clip_runs(points: &[Point], min: Point, max: Point) -> Vec<Vec<Point>> {
    let inside = |p: &Point| p.0 >= min.0 && p.0 <= max.0 && p.1 >= min.1 && p.1 <= max.1;
    let mut runs = vec![];
    let mut run = vec![];
    for p in points {
        if inside(p) {
            run.push(*p);
        } else if !run.is_empty() {
            runs.push(std::mem::take(&mut run));
        }
    }
    if !run.is_empty() {
        runs.push(run);
    }
    runs.retain(|r| r.len() > 1);
    runs
}

/// The outline of a shape as a polygon (circles as 64-gons).
fn outline(shape: &Shape) -> Vec<Point> {
    match shape {
        Shape::Circle { centre, radius } => circle_points(pt(*centre), f64::from(*radius), 64, false),
        Shape::Box { centre, size, angle } => {
            rectangle(pt(*centre), f64::from(size[0]) / 2.0, f64::from(size[1]) / 2.0, f64::from(*angle))
        }
        Shape::Polygon { points } => points.iter().map(|p| pt(*p)).collect(),
        Shape::Segment { from, to, thickness } => {
            let (a, b) = (pt(*from), pt(*to));
            let length = (b.0 - a.0).hypot(b.1 - a.1);
            let angle = (b.1 - a.1).atan2(b.0 - a.0);
            rectangle(((a.0 + b.0) / 2.0, (a.1 + b.1) / 2.0), length / 2.0, f64::from(*thickness) / 2.0, angle)
        }
    }
}

/// The corners of a rectangle with half sides `hx`, `hy` rotated by `angle` about `centre`.
fn rectangle(centre: Point, hx: f64, hy: f64, angle: f64) -> Vec<Point> {
    let (sin, cos) = angle.sin_cos();
    [(-hx, -hy), (hx, -hy), (hx, hy), (-hx, hy)]
        .into_iter()
        .map(|(x, y)| (centre.0 + x * cos - y * sin, centre.1 + x * sin + y * cos))
        .collect()
}

fn closed(mut points: Vec<Point>) -> Vec<Point> {
    if let Some(first) = points.first().copied() {
        points.push(first);
    }
    points
}

/// The point that moves with a shape: a circle's or box's centre, a polygon's vertex mean, a
/// segment's midpoint.
fn centre(shape: &Shape) -> Point {
    match shape {
        Shape::Circle { centre, .. } | Shape::Box { centre, .. } => pt(*centre),
        Shape::Polygon { points } => {
            let n = points.len() as f64;
            let (sx, sy) = points.iter().fold((0.0, 0.0), |(sx, sy), p| (sx + f64::from(p[0]), sy + f64::from(p[1])));
            (sx / n, sy / n)
        }
        Shape::Segment { from, to, .. } => pt([(from[0] + to[0]) / 2.0, (from[1] + to[1]) / 2.0]),
    }
}

/// The closed path of a point that is at `start` at `t = 0` under `motion`: a circle about a
/// rotation's pivot, or the waypoint loop shifted so that it passes through `start` at the loop's
/// `offset` (the group translates along the loop keeping its orientation).
fn centre_path(motion: &Motion, start: Point) -> Vec<Point> {
    match motion {
        Motion::Rotation { pivot, .. } => {
            let pivot = pt(*pivot);
            let radius = (start.0 - pivot.0).hypot(start.1 - pivot.1);
            circle_points(pivot, radius, 180, true)
        }
        Motion::WaypointLoop { waypoints, offset, .. } => {
            let corners: Vec<Point> = waypoints.iter().map(|p| pt(*p)).collect();
            let origin = point_along(&corners, f64::from(*offset));
            let shift = (start.0 - origin.0, start.1 - origin.1);
            closed(corners.into_iter().map(|p| (p.0 + shift.0, p.1 + shift.1)).collect())
        }
    }
}

/// The point `arc` metres along the closed polyline through `corners` from `corners[0]`.
fn point_along(corners: &[Point], arc: f64) -> Point {
    let n = corners.len();
    let length: f64 = (0..n).map(|i| distance(corners[i], corners[(i + 1) % n])).sum();
    if length <= 0.0 {
        return corners[0];
    }
    let mut remaining = arc.rem_euclid(length);
    for i in 0..n {
        let (a, b) = (corners[i], corners[(i + 1) % n]);
        let segment = distance(a, b);
        if remaining < segment {
            let f = remaining / segment;
            return (a.0 + (b.0 - a.0) * f, a.1 + (b.1 - a.1) * f);
        }
        remaining -= segment;
    }
    corners[0]
}

fn distance(a: Point, b: Point) -> f64 {
    (b.0 - a.0).hypot(b.1 - a.1)
}

/// The grid rule's points outside its exclusion squares (before the clearance and separation
/// checks, which depend on the world and the previous goal).
fn grid_points(grid: &lfrl_sim::GridGoalRule) -> Vec<Point> {
    let (lo, hi, step) = (f64::from(grid.min), f64::from(grid.max), f64::from(grid.spacing));
    let count = ((hi - lo) / step + 1e-6).floor() as usize + 1;
    let values: Vec<f64> = (0..count.min(100_000)).map(|i| lo + step * i as f64).collect();
    let half = f64::from(grid.exclusion_half_size);
    let excluded = |x: f64, y: f64| {
        grid.exclusion_centres
            .iter()
            .any(|c| (x - f64::from(c[0])).abs() <= half + 1e-9 && (y - f64::from(c[1])).abs() <= half + 1e-9)
    };
    let mut points = vec![];
    for &x in &values {
        for &y in &values {
            if !excluded(x, y) {
                points.push((x, y));
            }
            if points.len() > 4000 {
                return points;
            }
        }
    }
    points
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_waypoint_loop_path_passes_through_the_shape_at_its_offset() {
        // Square loop of side 2 from (0, 0); offset 3 m is (2, 1) on the second side. A shape
        // centred at (2.5, 1) at t = 0 follows the loop shifted by (0.5, 0).
        let motion = Motion::WaypointLoop {
            waypoints: vec![[0.0, 0.0], [2.0, 0.0], [2.0, 2.0], [0.0, 2.0]],
            speed: 0.1,
            offset: 3.0,
        };
        let path = centre_path(&motion, (2.5, 1.0));
        assert_eq!(path, vec![(0.5, 0.0), (2.5, 0.0), (2.5, 2.0), (0.5, 2.0), (0.5, 0.0)]);
    }

    #[test]
    fn a_rotation_path_is_the_circle_about_the_pivot() {
        let path = centre_path(&Motion::Rotation { pivot: [1.0, 0.0], rate: 0.5 }, (1.0, 2.0));
        for p in path {
            assert!((distance(p, (1.0, 0.0)) - 2.0).abs() < 1e-9);
        }
    }

    #[test]
    fn a_segment_outline_is_its_box() {
        let corners = outline(&Shape::Segment { from: [0.0, 0.0], to: [2.0, 0.0], thickness: 0.2 });
        let expected = [(0.0, -0.1), (2.0, -0.1), (2.0, 0.1), (0.0, 0.1)];
        for (c, e) in corners.iter().zip(expected) {
            assert!(distance(*c, e) < 1e-6, "{c:?} != {e:?}");
        }
    }
}
