//! Learning curves as in the paper's Fig. 6: one panel per arena, episode return (a rolling mean
//! over episodes) against environment steps, one line per approach with its mean and a band of
//! ± one standard deviation over runs (seeds, and robots), and the arena's score requirement.

use anyhow::Result;
use plotters::coord::Shift;
use plotters::prelude::*;

use super::style::{
    CAPTION_SIZE, CHART_MARGIN, CHART_MARGIN_RIGHT, GREY, LEGEND_SIZE, MARGIN, NOTE_SIZE, X_LABEL_AREA, Y_LABEL_AREA,
};
use super::{Picture, drawing, text};

/// Episodes in the rolling mean of a run's returns (fewer while a run has fewer).
pub const ROLLING_EPISODES: usize = 20;
/// Points along the step axis where the runs' curves are averaged.
const GRID_POINTS: usize = 200;

const PANEL_WIDTH: u32 = 620;
const PANEL_HEIGHT: u32 = 430;
const HEADER_HEIGHT: u32 = 100;

/// One training run's episodes: `(global_step, episodic_return)` at each episode's end.
pub struct Run<'a> {
    /// Which line it belongs to: an index into [`CurvesPicture::approaches`].
    pub approach: usize,
    /// The panel it belongs to: an index into [`CurvesPicture::panels`].
    pub panel: usize,
    /// Its episodes, in order.
    pub episodes: &'a [(u64, f32)],
}

/// One arena's panel.
pub struct Panel {
    /// The arena's name, the panel's title.
    pub arena: String,
    /// The arena's score requirement, drawn as a dashed line.
    pub requirement: Option<f32>,
    /// The runs' budget of environment steps: the x axis' end.
    pub budget: u64,
    /// A column of `metrics.csv` the panel draws (`lfrl plot --metric`): the y axis' name;
    /// `None`: episode returns.
    pub metric: Option<String>,
}

/// A line's name and colour.
pub struct Approach {
    /// Legend text, e.g. `LFRL (from the shared model)`.
    pub label: String,
    /// Its colour.
    pub colour: RGBColor,
}

/// The picture: a title, a legend, and the panels in rows (of two for the experiments; one
/// panel: the whole width).
pub struct CurvesPicture<'a> {
    /// The title line.
    pub title: String,
    /// The lines' names and colours.
    pub approaches: Vec<Approach>,
    /// The panels, in order.
    pub panels: Vec<Panel>,
    /// Every run.
    pub runs: Vec<Run<'a>>,
    /// Episodes in the rolling mean of a run's returns.
    pub window: usize,
    /// What the runs' x values are.
    pub x_axis: XAxis,
    /// The line under the legend that says what the lines and bands are.
    pub note: String,
    /// The experiments' way of drawing, or `lfrl plot`'s.
    pub style: Style,
    /// The most panels in a row.
    pub max_columns: usize,
}

/// What the x values of [`Run::episodes`] are.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum XAxis {
    /// Environment steps.
    EnvSteps,
    /// Wall time since the run started, in milliseconds (drawn as seconds).
    WallMillis,
}

/// How lines, captions and the requirement's label are drawn.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Style {
    /// The experiments' (Fig. 6, Fig. 8): every run holds its last value to the panel's budget;
    /// a caption says `2 runs a line` (or `runs: 2 generic, 4 LFRL`) and whether the lines
    /// coincide; the requirement is labelled at the right.
    Experiment,
    /// `lfrl plot`'s, as rl-zoo3 draws runs: a line of one run is its own points, a line of
    /// several ends at its shortest run's last episode (no run drawn past its end); a caption
    /// says how many runs the panel draws; the requirement is labelled at the left, where the
    /// curves have not risen yet.
    Runs,
}

impl<'a> CurvesPicture<'a> {
    /// An experiment's picture (Fig. 6, Fig. 8): the rolling mean of [`ROLLING_EPISODES`]
    /// episodes against environment steps, panels in rows of two, lines to the budget.
    pub fn experiment(title: String, approaches: Vec<Approach>, panels: Vec<Panel>, runs: Vec<Run<'a>>) -> Self {
        CurvesPicture {
            title,
            approaches,
            panels,
            runs,
            window: ROLLING_EPISODES,
            x_axis: XAxis::EnvSteps,
            note: experiment_note(ROLLING_EPISODES),
            style: Style::Experiment,
            max_columns: 2,
        }
    }
}

/// The experiments' line under the legend.
pub fn experiment_note(window: usize) -> String {
    format!("lines: mean over runs of the rolling mean of {window} episodes; bands: ± one standard deviation over runs")
}

/// Mean and standard deviation over runs at one step; `n` runs had finished an episode by then.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Band {
    /// Environment step.
    pub step: f64,
    /// Mean over the runs.
    pub mean: f64,
    /// Population standard deviation over the runs (0 for one run).
    pub std: f64,
}

/// The rolling mean of `returns` over the last `window` episodes (fewer at the start).
pub fn rolling_mean(returns: &[f32], window: usize) -> Vec<f64> {
    let window = window.max(1);
    let mut sum = 0.0;
    let mut out = Vec::with_capacity(returns.len());
    for (i, &r) in returns.iter().enumerate() {
        sum += f64::from(r);
        if i >= window {
            sum -= f64::from(returns[i - window]);
        }
        out.push(sum / (i + 1).min(window) as f64);
    }
    out
}

/// Mean and spread over `runs` (each `(step, value)` pairs in step order, a step function
/// holding its last value) at `GRID_POINTS` steps up to `budget`; a step before every run's first
/// value is left out.
pub fn bands(runs: &[Vec<(u64, f64)>], budget: u64) -> Vec<Band> {
    let mut out = vec![];
    if runs.is_empty() {
        return out;
    }
    let mut cursors = vec![0usize; runs.len()];
    for g in 1..=GRID_POINTS {
        let step = (budget as f64 * g as f64 / GRID_POINTS as f64).round() as u64;
        let mut values = vec![];
        for (run, cursor) in runs.iter().zip(cursors.iter_mut()) {
            while *cursor < run.len() && run[*cursor].0 <= step {
                *cursor += 1;
            }
            if *cursor > 0 {
                values.push(run[*cursor - 1].1);
            }
        }
        if values.len() == runs.len() {
            let n = values.len() as f64;
            let mean = values.iter().sum::<f64>() / n;
            let var = values.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / n;
            out.push(Band { step: step as f64, mean, std: var.sqrt() });
        }
    }
    out
}

/// Legend: the first row's middle, a row's height, and the gap between its entries, pixels.
const LEGEND_Y: i32 = 62;
const LEGEND_ROW: i32 = 26;
const LEGEND_GAP: i32 = 30;
/// A legend entry's swatch and the space before its text, pixels.
const SWATCH: i32 = 44;

/// A legend entry's text width in the legend font (as a backend's `estimate_text_size`).
fn legend_text_width(label: &str) -> i32 {
    match text(LEGEND_SIZE).font.layout_box(label) {
        Ok(((x0, _), (x1, _))) => x1 - x0,
        Err(_) => 9 * label.chars().count() as i32,
    }
}

impl CurvesPicture<'_> {
    fn columns(&self) -> usize {
        self.panels.len().clamp(1, self.max_columns.max(1))
    }

    fn rows(&self) -> usize {
        self.panels.len().div_ceil(self.columns()).max(1)
    }

    /// Whether any panel draws a score requirement (the legend names it).
    fn has_requirement(&self) -> bool {
        self.panels.iter().any(|p| p.requirement.is_some())
    }

    /// The legend's entries, `(label, colour)`, `None` for the dashed requirement, each at its
    /// `(x, row)`: entries go left to right, onto a new row when the next would pass the edge.
    fn legend(&self) -> Vec<(Option<usize>, i32, i32)> {
        let width = self.size_without_legend().0 as i32;
        let mut entries: Vec<(Option<usize>, i32)> =
            self.approaches.iter().enumerate().map(|(i, a)| (Some(i), legend_text_width(&a.label))).collect();
        if self.has_requirement() {
            entries.push((None, legend_text_width("score requirement")));
        }
        let (mut x, mut row) = (MARGIN, 0);
        let mut placed = Vec::with_capacity(entries.len());
        for (entry, text_width) in entries {
            if x > MARGIN && x + SWATCH + text_width > width - MARGIN {
                (x, row) = (MARGIN, row + 1);
            }
            placed.push((entry, x, row));
            x += SWATCH + text_width + LEGEND_GAP;
        }
        placed
    }

    /// Rows of the legend (at least one).
    fn legend_rows(&self) -> i32 {
        self.legend().iter().map(|e| e.2 + 1).max().unwrap_or(1)
    }

    /// Always at least two panels wide, for the header's legend: a single panel spans the width.
    fn size_without_legend(&self) -> (u32, u32) {
        let columns = self.columns().max(2) as u32;
        (PANEL_WIDTH * columns, HEADER_HEIGHT + PANEL_HEIGHT * self.rows() as u32)
    }

    /// Whether `approach`'s line has a band somewhere (the experiments': always).
    fn banded(&self, approach: usize) -> bool {
        match self.style {
            Style::Experiment => true,
            Style::Runs => (0..self.panels.len()).any(|panel| {
                let runs = self.runs.iter().filter(|r| r.panel == panel && r.approach == approach);
                runs.filter(|r| !r.episodes.is_empty()).count() > 1
            }),
        }
    }

    /// The bands of `approach` in `panel`, and how many runs they average.
    fn panel_bands(&self, panel: usize, approach: usize) -> (Vec<Band>, usize) {
        let runs: Vec<Vec<(u64, f64)>> = self
            .runs
            .iter()
            .filter(|r| r.panel == panel && r.approach == approach && !r.episodes.is_empty())
            .map(|r| {
                let returns: Vec<f32> = r.episodes.iter().map(|e| e.1).collect();
                let smooth = rolling_mean(&returns, self.window);
                r.episodes.iter().map(|e| e.0).zip(smooth).collect()
            })
            .collect();
        let end = match self.style {
            Style::Experiment => self.panels[panel].budget,
            // One run: its own points.
            Style::Runs if runs.len() == 1 => {
                let points = runs[0].iter().map(|&(step, mean)| Band { step: step as f64, mean, std: 0.0 });
                return (points.collect(), 1);
            }
            Style::Runs => runs.iter().filter_map(|r| r.last().map(|p| p.0)).min().unwrap_or(0),
        };
        (bands(&runs, end), runs.len())
    }
}

impl Picture for CurvesPicture<'_> {
    fn size(&self) -> (u32, u32) {
        let (width, height) = self.size_without_legend();
        (width, height + (LEGEND_ROW * (self.legend_rows() - 1)) as u32)
    }

    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> Result<()> {
        root.fill(&WHITE).map_err(drawing)?;
        let extra = LEGEND_ROW * (self.legend_rows() - 1);
        let (header, body) = root.split_vertically(HEADER_HEIGHT as i32 + extra);
        super::draw_title(&header, &self.title, self.size().0)?;
        // Legend: one entry per approach, then the band and the requirement.
        for (entry, x, row) in self.legend() {
            let y = LEGEND_Y + LEGEND_ROW * row;
            match entry {
                Some(i) => {
                    let approach = &self.approaches[i];
                    if self.banded(i) {
                        header
                            .draw(&Rectangle::new([(x, y - 8), (x + 36, y + 8)], approach.colour.mix(0.2).filled()))
                            .map_err(drawing)?;
                    }
                    header
                        .draw(&PathElement::new(vec![(x, y), (x + 36, y)], approach.colour.stroke_width(3)))
                        .map_err(drawing)?;
                    header
                        .draw(&Text::new(approach.label.clone(), (x + SWATCH, y - 9), text(LEGEND_SIZE)))
                        .map_err(drawing)?;
                }
                None => {
                    for dash in 0..4 {
                        header
                            .draw(&PathElement::new(
                                vec![(x + dash * 10, y), (x + dash * 10 + 6, y)],
                                BLACK.stroke_width(2),
                            ))
                            .map_err(drawing)?;
                    }
                    header
                        .draw(&Text::new("score requirement", (x + SWATCH, y - 9), text(LEGEND_SIZE)))
                        .map_err(drawing)?;
                }
            }
        }
        header.draw(&Text::new(self.note.clone(), (MARGIN, 82 + extra), text(NOTE_SIZE))).map_err(drawing)?;

        let cells = body.split_evenly((self.rows(), self.columns()));
        for (index, (panel, cell)) in self.panels.iter().zip(&cells).enumerate() {
            self.draw_panel(index, panel, cell)?;
        }
        Ok(())
    }
}

impl CurvesPicture<'_> {
    /// Whether panel `index` has no run at all (a signal stopped the experiment before its arena).
    fn not_run(&self, index: usize) -> bool {
        !self.runs.iter().any(|r| r.panel == index)
    }

    /// What the caption of panel `index` says beside the arena's name, from the lines' bands and
    /// run counts.
    fn caption(&self, index: usize, panel: &Panel, lines: &[(Vec<Band>, usize)]) -> String {
        match self.style {
            Style::Experiment if self.not_run(index) => format!("{} (not run)", panel.arena),
            Style::Experiment => {
                // "2 runs a line", or "runs: 2 generic, 4 LFRL" when the counts differ (each
                // label up to its parenthesis).
                let counts = if lines.iter().all(|l| l.1 == lines[0].1) {
                    match lines.first().map_or(0, |l| l.1) {
                        1 => "1 run a line".to_string(),
                        n => format!("{n} runs a line"),
                    }
                } else {
                    let each: Vec<String> = lines
                        .iter()
                        .zip(&self.approaches)
                        .map(|(l, a)| format!("{} {}", l.1, a.label.split(" (").next().unwrap_or("")))
                        .collect();
                    format!("runs: {}", each.join(", "))
                };
                // Lines that coincide (LFRL's first arena is the generic runs themselves) are named.
                let same = lines.len() > 1 && lines.iter().all(|l| l.0 == lines[0].0) && !lines[0].0.is_empty();
                let note = if same { "; the lines coincide" } else { "" };
                format!("{} ({counts}{note})", panel.arena)
            }
            Style::Runs => {
                let runs: usize = lines.iter().map(|l| l.1).sum();
                format!("{} ({})", panel.arena, if runs == 1 { "1 run".to_string() } else { format!("{runs} runs") })
            }
        }
    }

    fn draw_panel<DB: DrawingBackend>(&self, index: usize, panel: &Panel, area: &DrawingArea<DB, Shift>) -> Result<()> {
        let lines: Vec<(Vec<Band>, usize)> =
            (0..self.approaches.len()).map(|approach| self.panel_bands(index, approach)).collect();
        // The y range: every band and the requirement, with a margin.
        let (lo, hi) = y_range(&lines, panel.requirement);
        let pad = (hi - lo) * 0.06;
        let budget = panel.budget.max(1) as f64;
        let (x_desc, seconds) = match self.x_axis {
            XAxis::EnvSteps => ("environment steps", false),
            XAxis::WallMillis => ("wall time (s)", true),
        };
        let x_label = |v: &f64| if seconds { seconds_label(*v / 1000.0, budget / 1000.0) } else { steps_label(*v) };
        let mut chart = ChartBuilder::on(area)
            .caption(self.caption(index, panel, &lines), text(CAPTION_SIZE))
            .margin(CHART_MARGIN)
            .margin_right(CHART_MARGIN_RIGHT)
            .x_label_area_size(X_LABEL_AREA)
            .y_label_area_size(Y_LABEL_AREA)
            .build_cartesian_2d(0.0..budget, (lo - pad)..(hi + pad))
            .map_err(drawing)?;
        let mut mesh = chart.configure_mesh();
        let span = hi - lo + 2.0 * pad;
        let y_label = |v: &f64| if panel.metric.is_some() { value_label(*v, span) } else { format!("{v:.0}") };
        mesh.x_desc(x_desc)
            .y_desc(panel.metric.as_deref().unwrap_or("episode return"))
            .x_labels(6)
            .y_labels(6)
            .x_label_formatter(&x_label)
            .y_label_formatter(&y_label);
        super::style::mesh(&mut mesh).draw().map_err(drawing)?;
        for ((bands, n_runs), approach) in lines.iter().zip(&self.approaches) {
            // A band of one run has no width (the experiments draw it all the same).
            if bands.is_empty() || (*n_runs == 1 && self.style == Style::Runs) {
                continue;
            }
            let mut outline: Vec<(f64, f64)> = bands.iter().map(|b| (b.step, b.mean + b.std)).collect();
            outline.extend(bands.iter().rev().map(|b| (b.step, b.mean - b.std)));
            chart
                .draw_series(std::iter::once(Polygon::new(outline, approach.colour.mix(0.18).filled())))
                .map_err(drawing)?;
        }
        for ((bands, _), approach) in lines.iter().zip(&self.approaches) {
            chart
                .draw_series(LineSeries::new(bands.iter().map(|b| (b.step, b.mean)), approach.colour.stroke_width(2)))
                .map_err(drawing)?;
            // A line of one point draws nothing: a dot shows it.
            if let [only] = bands.as_slice() {
                chart
                    .draw_series(std::iter::once(Circle::new((only.step, only.mean), 4, approach.colour.filled())))
                    .map_err(drawing)?;
            }
        }
        if self.not_run(index) {
            let centre = plotters::style::text_anchor::Pos::new(
                plotters::style::text_anchor::HPos::Center,
                plotters::style::text_anchor::VPos::Center,
            );
            let style = text(CAPTION_SIZE).color(&GREY).pos(centre);
            chart
                .draw_series(std::iter::once(Text::new("not run", (budget / 2.0, (lo + hi) / 2.0), style)))
                .map_err(drawing)?;
        }
        if let Some(r) = panel.requirement {
            let r = f64::from(r);
            chart
                .draw_series(DashedLineSeries::new(vec![(0.0, r), (budget, r)], 8, 6, BLACK.stroke_width(2)))
                .map_err(drawing)?;
            let right = (plotters::style::text_anchor::HPos::Right, budget * 0.99);
            let (h_pos, x) = match self.style {
                Style::Experiment => right,
                Style::Runs => {
                    // Where fewer line points fall in the label's box: a third of the width,
                    // from the requirement up to about 20 pixels over it.
                    let label_height = (hi - lo + 2.0 * pad) * 20.0 / f64::from(area.dim_in_pixel().1.max(1));
                    let clashes = |from: f64, to: f64| {
                        let points = lines.iter().flat_map(|(bands, _)| bands);
                        points
                            .filter(|b| b.step >= from && b.step <= to && b.mean >= r && b.mean <= r + label_height)
                            .count()
                    };
                    if clashes(0.0, budget / 3.0) <= clashes(budget * 2.0 / 3.0, budget) {
                        (plotters::style::text_anchor::HPos::Left, budget * 0.01)
                    } else {
                        right
                    }
                }
            };
            let anchor = text(NOTE_SIZE)
                .pos(plotters::style::text_anchor::Pos::new(h_pos, plotters::style::text_anchor::VPos::Bottom));
            chart
                .draw_series(std::iter::once(Text::new(format!("requirement {r:.0}"), (x, r + pad * 0.15), anchor)))
                .map_err(drawing)?;
        }
        Ok(())
    }
}

/// The y range of a panel's `lines` and `requirement` (before its margin): every band, the
/// requirement over 0 when there is no line, ±1 around a flat range.
fn y_range(lines: &[(Vec<Band>, usize)], requirement: Option<f32>) -> (f64, f64) {
    let mut lo = f64::INFINITY;
    let mut hi = f64::NEG_INFINITY;
    for band in lines.iter().flat_map(|(bands, _)| bands) {
        lo = lo.min(band.mean - band.std);
        hi = hi.max(band.mean + band.std);
    }
    if let Some(r) = requirement {
        lo = lo.min(f64::from(r));
        hi = hi.max(f64::from(r));
    }
    if lines.iter().all(|(bands, _)| bands.is_empty()) && lo.is_finite() {
        // No line: the requirement over 0, rather than a range of ±1 around it.
        (lo, hi) = (lo.min(0.0), hi.max(0.0));
    }
    if !lo.is_finite() {
        (lo, hi) = (-1.0, 1.0);
    }
    if hi - lo < 1e-6 {
        (lo, hi) = (lo - 1.0, hi + 1.0);
    }
    (lo, hi)
}

/// `12`, `2.5`, `0.25`: seconds for an axis label, with the decimals an axis ending at `end`
/// seconds needs.
fn seconds_label(seconds: f64, end: f64) -> String {
    if end >= 20.0 {
        steps_label(seconds)
    } else if end >= 2.0 {
        format!("{seconds:.1}")
    } else {
        format!("{seconds:.2}")
    }
}

/// `-12`, `0.25`, `0.0213`, `3.20e-7`: a metric's value for an axis label, with the decimals an
/// axis spanning `span` needs (one more than the span's first digit).
fn value_label(value: f64, span: f64) -> String {
    if span < 1e-5 && value != 0.0 {
        return format!("{value:.2e}");
    }
    let decimals = (1.0 - span.max(1e-5).log10().floor()).clamp(0.0, 6.0) as usize;
    format!("{value:.decimals$}")
}

/// `250k`, `1.5M`, `800`: a step count for an axis label.
fn steps_label(steps: f64) -> String {
    let trim = |s: String| if s.contains('.') { s.trim_end_matches('0').trim_end_matches('.').to_string() } else { s };
    if steps.abs() >= 1e6 {
        format!("{}M", trim(format!("{:.2}", steps / 1e6)))
    } else if steps.abs() >= 1e3 {
        format!("{}k", trim(format!("{:.1}", steps / 1e3)))
    } else {
        format!("{steps:.0}")
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rolling_mean_averages_the_last_window_episodes() {
        // [1, 2, 3, 4] over 2: 1, 1.5, 2.5, 3.5.
        assert_eq!(rolling_mean(&[1.0, 2.0, 3.0, 4.0], 2), vec![1.0, 1.5, 2.5, 3.5]);
    }

    #[test]
    fn bands_hold_each_run_s_last_value_and_skip_steps_before_every_run_started() {
        // Budget 200: grid steps 1, 2, .., 200. Run a has values from step 50, run b from 100.
        let a = vec![(50, 1.0), (150, 3.0)];
        let b = vec![(100, 3.0)];
        let bands = bands(&[a, b], 200);
        assert_eq!(bands.first().unwrap(), &Band { step: 100.0, mean: 2.0, std: 1.0 });
        assert_eq!(bands.last().unwrap(), &Band { step: 200.0, mean: 3.0, std: 0.0 });
        assert_eq!(bands.len(), 101);
    }

    #[test]
    fn a_long_legend_wraps_onto_rows_within_the_width_and_the_picture_grows_by_them() {
        lfrl_render::register_fonts();
        let panel = || Panel { arena: "env1".into(), requirement: Some(1.0), budget: 100, metric: None };
        let picture = |n: usize| CurvesPicture {
            approaches: (0..n)
                .map(|i| Approach {
                    label: format!("a-rather-long-run-folder-name-s{i}"),
                    colour: crate::plot::style::BLUE,
                })
                .collect(),
            style: Style::Runs,
            ..CurvesPicture::experiment("title".into(), vec![], vec![panel(), panel()], vec![])
        };
        assert_eq!(picture(2).legend_rows(), 1);
        assert_eq!(picture(2).size(), (1240, 530));
        let long = picture(9);
        let rows = long.legend_rows();
        assert!(rows >= 3, "9 long labels and the requirement take rows: {rows}");
        assert_eq!(long.size(), (1240, 530 + 26 * (rows as u32 - 1)));
        for (entry, x, _) in long.legend() {
            let label = entry.map_or("score requirement".to_string(), |i| long.approaches[i].label.clone());
            assert!(x + SWATCH + legend_text_width(&label) <= 1240 - MARGIN, "{label} passes the edge");
        }
    }

    #[test]
    fn a_line_of_one_run_is_its_own_points_and_of_several_ends_at_the_shortest() {
        let a = [(10, 1.0), (20, 3.0)];
        let b = [(10, 3.0), (15, 5.0), (30, 7.0)];
        let panel = Panel { arena: "env1".into(), requirement: None, budget: 40, metric: None };
        let runs = vec![
            Run { approach: 0, panel: 0, episodes: &a },
            Run { approach: 1, panel: 0, episodes: &a },
            Run { approach: 1, panel: 0, episodes: &b },
        ];
        let approaches = vec![
            Approach { label: "a".into(), colour: crate::plot::style::BLUE },
            Approach { label: "ab".into(), colour: crate::plot::style::RED },
        ];
        let picture = CurvesPicture {
            window: 1,
            style: Style::Runs,
            ..CurvesPicture::experiment("title".into(), approaches, vec![panel], runs)
        };
        let (one, n) = picture.panel_bands(0, 0);
        assert_eq!(n, 1);
        assert_eq!(one, vec![Band { step: 10.0, mean: 1.0, std: 0.0 }, Band { step: 20.0, mean: 3.0, std: 0.0 }]);
        // a and b: from step 10 (both started) to 20 (a's last episode); at 20, a holds 3 and b 5.
        let (two, n) = picture.panel_bands(0, 1);
        assert_eq!(n, 2);
        assert_eq!(two.first().unwrap(), &Band { step: 10.0, mean: 2.0, std: 1.0 });
        assert_eq!(two.last().unwrap(), &Band { step: 20.0, mean: 4.0, std: 1.0 });
        assert!(picture.banded(1) && !picture.banded(0));
    }

    #[test]
    fn captions_count_the_runs_and_name_a_panel_without_any() {
        let a = [(10, 1.0), (20, 3.0)];
        let panel = |arena: &str| Panel { arena: arena.into(), requirement: None, budget: 40, metric: None };
        let runs = vec![Run { approach: 0, panel: 0, episodes: &a }, Run { approach: 1, panel: 0, episodes: &a }];
        let approaches = vec![
            Approach { label: "from scratch".into(), colour: crate::plot::style::BLUE },
            Approach { label: "LFRL (from the shared model)".into(), colour: crate::plot::style::RED },
        ];
        let picture = CurvesPicture::experiment("t".into(), approaches, vec![panel("env1"), panel("env2")], runs);
        let caption = |index: usize| {
            let lines: Vec<(Vec<Band>, usize)> = (0..2).map(|approach| picture.panel_bands(index, approach)).collect();
            picture.caption(index, &picture.panels[index], &lines)
        };
        assert_eq!(caption(0), "env1 (1 run a line; the lines coincide)");
        assert_eq!(caption(1), "env2 (not run)", "a signal stopped the experiment before env2");
        let one_line = CurvesPicture { runs: vec![Run { approach: 0, panel: 0, episodes: &a }], ..picture };
        let lines: Vec<(Vec<Band>, usize)> = (0..2).map(|approach| one_line.panel_bands(0, approach)).collect();
        assert_eq!(one_line.caption(0, &one_line.panels[0], &lines), "env1 (runs: 1 from scratch, 0 LFRL)");
    }

    #[test]
    fn seconds_labels_have_the_decimals_the_axis_needs() {
        assert_eq!(seconds_label(1.25, 1.5), "1.25");
        assert_eq!(seconds_label(2.5, 3.0), "2.5");
        assert_eq!(seconds_label(1500.0, 3000.0), "1.5k");
    }

    #[test]
    fn value_labels_have_the_decimals_the_axis_needs() {
        assert_eq!(value_label(-12.4, 40.0), "-12");
        assert_eq!(value_label(0.25, 5.0), "0.2");
        assert_eq!(value_label(0.25, 0.6), "0.25");
        assert_eq!(value_label(0.02125, 0.009), "0.0213");
        assert_eq!(value_label(3.2e-7, 1e-6), "3.20e-7");
    }

    #[test]
    fn step_labels_are_short() {
        assert_eq!(steps_label(250_000.0), "250k");
        assert_eq!(steps_label(1_500_000.0), "1.5M");
        assert_eq!(steps_label(800.0), "800");
        assert_eq!(steps_label(0.0), "0");
    }
}
