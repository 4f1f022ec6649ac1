//! Table 1 as a picture: per test arena a group of bars, one per model, each the mean number of
//! environment steps its runs took to meet the arena's requirement, with a ± one standard
//! deviation whisker, a dot per run, and runs that did not meet it within the budget marked at
//! the budget line.

use anyhow::Result;
use plotters::coord::Shift;
use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, Pos, VPos};

use lfrl_lab::Approach;

use super::style::{
    BLUE, CAPTION_SIZE, CHART_MARGIN, CHART_MARGIN_RIGHT, GREY, LEGEND_SIZE, MARGIN, NOTE_SIZE, RED, SMALL_SIZE,
    WIDE_Y_LABEL_AREA, X_LABEL_AREA,
};
use super::{Picture, drawing, text};

const WIDTH: u32 = 1240;
const HEIGHT: u32 = 640;
const HEADER_HEIGHT: u32 = 96;

/// Steps to the requirement of every run, per test arena and model.
pub struct Table1Picture {
    /// The title line.
    pub title: String,
    /// Test arenas: the groups, left to right.
    pub tests: Vec<String>,
    /// Models: the bars of a group (`generic1`.., `shared`, `scratch`).
    pub models: Vec<Approach>,
    /// Each test run's budget of environment steps.
    pub budget: u64,
    /// `steps[test][model]`: each run's steps to the requirement, `None` when not met.
    pub steps: Vec<Vec<Vec<Option<u64>>>>,
}

/// A bar's colour: generic models in blues (darker for later arenas), shared red, scratch grey.
fn colour(models: &[Approach], index: usize) -> RGBColor {
    let is_generic = |m: &&Approach| matches!(m, Approach::GenericModel(_));
    match models[index] {
        Approach::Shared => return RED,
        Approach::Scratch => return GREY,
        _ => {}
    }
    let generics = models.iter().filter(is_generic).count().max(1);
    let k = models[..index].iter().filter(is_generic).count();
    let t = if generics == 1 { 1.0 } else { k as f64 / (generics - 1) as f64 };
    let mix = |light: u8, dark: u8| (f64::from(light) + (f64::from(dark) - f64::from(light)) * t).round() as u8;
    RGBColor(mix(158, BLUE.0 / 2), mix(202, BLUE.1 / 2), mix(225, BLUE.2))
}

/// What a model's legend entry says.
fn label(model: Approach) -> String {
    match model {
        Approach::Shared => "shared (LFRL)".into(),
        Approach::Scratch => "from scratch".into(),
        Approach::GenericModel(k) => format!("generic {k}"),
        other => other.to_string(),
    }
}

/// Mean and population standard deviation of `values` (`None` when empty).
fn mean_std(values: &[f64]) -> Option<(f64, f64)> {
    if values.is_empty() {
        return None;
    }
    let n = values.len() as f64;
    let mean = values.iter().sum::<f64>() / n;
    Some((mean, (values.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / n).sqrt()))
}

impl Table1Picture {
    /// The legend under the title: the models, then the markers, and the line saying what
    /// bars and whiskers are.
    fn draw_legend<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> Result<()> {
        let mut x = MARGIN;
        let y = 58;
        for (i, model) in self.models.iter().enumerate() {
            root.draw(&Rectangle::new([(x, y - 8), (x + 26, y + 8)], colour(&self.models, i).filled()))
                .map_err(drawing)?;
            let name = label(*model);
            let width = root.estimate_text_size(&name, &text(LEGEND_SIZE)).map_err(drawing)?.0 as i32;
            root.draw(&Text::new(name, (x + 32, y - 9), text(LEGEND_SIZE))).map_err(drawing)?;
            x += 32 + width + 24;
        }
        root.draw(&Circle::new((x + 6, y), 4, BLACK.filled())).map_err(drawing)?;
        root.draw(&Text::new("a run", (x + 16, y - 9), text(LEGEND_SIZE))).map_err(drawing)?;
        x += 80;
        root.draw(&Cross::new((x + 6, y), 5, RED.stroke_width(2))).map_err(drawing)?;
        root.draw(&Text::new("not met within the budget", (x + 16, y - 9), text(LEGEND_SIZE))).map_err(drawing)?;
        root.draw(&Text::new(
            "bars: mean steps to the requirement of the runs that met it; whiskers: ± one standard deviation",
            (MARGIN, 78),
            text(NOTE_SIZE),
        ))
        .map_err(drawing)?;
        Ok(())
    }
}

impl Picture for Table1Picture {
    fn size(&self) -> (u32, u32) {
        (WIDTH, HEIGHT)
    }

    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> Result<()> {
        root.fill(&WHITE).map_err(drawing)?;
        super::draw_title(root, &self.title, WIDTH)?;
        self.draw_legend(root)?;

        let (_, body) = root.split_vertically(HEADER_HEIGHT);
        let n_tests = self.tests.len().max(1);
        let budget = self.budget.max(1) as f64;
        let mut chart = ChartBuilder::on(&body)
            .margin(CHART_MARGIN)
            .margin_right(CHART_MARGIN_RIGHT)
            .x_label_area_size(X_LABEL_AREA)
            .y_label_area_size(WIDE_Y_LABEL_AREA)
            .build_cartesian_2d(0.0..n_tests as f64, 0.0..budget * 1.1)
            .map_err(drawing)?;
        let mut mesh = chart.configure_mesh();
        mesh.disable_x_mesh()
            .x_labels(0)
            .x_label_formatter(&|_| String::new())
            .y_desc("environment steps to the requirement")
            .y_labels(8)
            .y_label_formatter(&|v| format!("{v:.0}"));
        super::style::mesh(&mut mesh).draw().map_err(drawing)?;
        chart
            .draw_series(DashedLineSeries::new(
                vec![(0.0, budget), (n_tests as f64, budget)],
                8,
                6,
                BLACK.stroke_width(1),
            ))
            .map_err(drawing)?;
        let right_bottom = Pos::new(HPos::Right, VPos::Bottom);
        chart
            .draw_series(std::iter::once(Text::new(
                format!("budget {}", self.budget),
                (n_tests as f64 - 0.01, budget * 1.012),
                text(NOTE_SIZE).pos(right_bottom),
            )))
            .map_err(drawing)?;

        let n_models = self.models.len().max(1);
        let width = 0.8 / n_models as f64;
        for (t, test) in self.tests.iter().enumerate() {
            for m in 0..self.models.len() {
                let runs = &self.steps[t][m];
                let left = t as f64 + 0.1 + m as f64 * width;
                let (a, b) = (left + width * 0.1, left + width * 0.9);
                let centre = (a + b) / 2.0;
                let met: Vec<f64> = runs.iter().flatten().map(|&s| s as f64).collect();
                let fill = colour(&self.models, m);
                if let Some((mean, std)) = mean_std(&met) {
                    chart
                        .draw_series(std::iter::once(Rectangle::new([(a, 0.0), (b, mean)], fill.filled())))
                        .map_err(drawing)?;
                    if met.len() > 1 {
                        let whisker = vec![(centre, (mean - std).max(0.0)), (centre, mean + std)];
                        chart
                            .draw_series(std::iter::once(PathElement::new(whisker, BLACK.stroke_width(2))))
                            .map_err(drawing)?;
                    }
                }
                // Each run: a dot where it met the requirement, a cross at the budget where not.
                for (i, run) in runs.iter().enumerate() {
                    let jitter = (i as f64 - (runs.len() as f64 - 1.0) / 2.0) * width * 0.15;
                    match run {
                        Some(s) => chart
                            .draw_series(std::iter::once(Circle::new((centre + jitter, *s as f64), 3, BLACK.filled())))
                            .map_err(drawing)?,
                        None => chart
                            .draw_series(std::iter::once(Cross::new((centre + jitter, budget), 5, RED.stroke_width(2))))
                            .map_err(drawing)?,
                    };
                }
                // No run: a signal stopped the experiment before it.
                let count =
                    if runs.is_empty() { "not run".to_string() } else { format!("met {}/{}", met.len(), runs.len()) };
                chart
                    .draw_series(std::iter::once(Text::new(
                        count,
                        (centre, budget * 1.09),
                        text(SMALL_SIZE).pos(Pos::new(HPos::Center, VPos::Top)),
                    )))
                    .map_err(drawing)?;
            }
            // The arena's name under its group, in the x label band.
            let (px, py) = chart.backend_coord(&(t as f64 + 0.5, 0.0));
            root.draw(&Text::new(
                test.clone(),
                (px, py + 10),
                text(CAPTION_SIZE).pos(Pos::new(HPos::Center, VPos::Top)),
            ))
            .map_err(drawing)?;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn mean_std_of_runs_that_met_the_requirement() {
        // [100, 300]: mean 200, population std 100.
        assert_eq!(mean_std(&[100.0, 300.0]), Some((200.0, 100.0)));
        assert_eq!(mean_std(&[]), None);
    }

    #[test]
    fn generic_models_go_from_light_to_dark_blue() {
        let models = Approach::table1(2);
        assert_eq!(colour(&models, 0), RGBColor(158, 202, 225));
        assert_eq!(colour(&models, 1), RGBColor(15, 59, 180));
        assert_eq!(colour(&models, 2), RED);
        assert_eq!(colour(&models, 3), GREY);
    }
}
