//! The experiments' pictures, built from their typed results or from the rows of their folders:
//! Fig. 6 ([`curves_picture`]), Table 1 ([`table1_picture`]) and Fig. 8 ([`transfer_picture`]).
//! The experiments draw them as they end, `lfrl plot` again from a folder.

use lfrl_lab::Approach;

use super::curves::{self, CurvesPicture, Panel, Run};
use super::style::{BLUE, GREY, RED};
use super::table::Table1Picture;

/// `1 seed`, `3 seeds`.
fn seeds(n: usize) -> String {
    if n == 1 { "1 seed".to_string() } else { format!("{n} seeds") }
}

/// The lines of Fig. 6, in order: `(approach, legend label, colour)`, generic in blue and LFRL
/// in red.
pub const LIFELONG_APPROACHES: [(Approach, &str, plotters::style::RGBColor); 2] = [
    (Approach::Generic, "generic (each arena from scratch)", BLUE),
    (Approach::Lfrl, "LFRL (from the previous shared model)", RED),
];

/// The lines of Fig. 8, in order: `(approach, legend label, colour)`.
pub const TRANSFER_APPROACHES: [(Approach, &str, plotters::style::RGBColor); 3] = [
    (Approach::Scratch, "from scratch", GREY),
    (Approach::Params, "parameter transfer", RED),
    (Approach::Features, "feature extractor", BLUE),
];

/// The lines of `approaches` as the picture's.
fn lines(approaches: &[(Approach, &str, plotters::style::RGBColor)]) -> Vec<curves::Approach> {
    approaches.iter().map(|(_, label, colour)| curves::Approach { label: label.to_string(), colour: *colour }).collect()
}

/// The paper's Fig. 6: a panel per arena of `arenas` (name and score requirement), in their
/// order, over `budget` steps; `runs` are `(approach, arena, episodes)`, a run of another
/// approach than [`LIFELONG_APPROACHES`]' or in no arena of `arenas` left out. `lfrl lifelong`
/// draws it from its results, `lfrl plot` from `curves.csv`.
pub fn curves_picture<'a>(
    arenas: &[(String, Option<f32>)],
    budget: u64,
    n_seeds: usize,
    runs: impl IntoIterator<Item = (Approach, &'a str, &'a [(u64, f32)])>,
) -> CurvesPicture<'a> {
    let panels: Vec<Panel> = arenas
        .iter()
        .map(|(arena, requirement)| Panel { arena: arena.clone(), requirement: *requirement, budget, metric: None })
        .collect();
    let runs = runs
        .into_iter()
        .filter_map(|(approach, arena, episodes)| {
            let line = LIFELONG_APPROACHES.iter().position(|a| a.0 == approach)?;
            let panel = arenas.iter().position(|a| a.0 == arena)?;
            Some(Run { approach: line, panel, episodes })
        })
        .collect();
    CurvesPicture::experiment(
        format!("Lifelong learning (Fig. 6): episode return against environment steps, {}", seeds(n_seeds)),
        lines(&LIFELONG_APPROACHES),
        panels,
        runs,
    )
}

/// Table 1 as a picture: per test arena of `tests` a bar per model of `models`, from each run's
/// steps to the requirement (`steps(test, model)`, `None` when not met within `budget`).
/// `reproduce table1` draws it from its results, `lfrl plot` from `table1.csv`.
pub fn table1_picture(
    n_seeds: usize,
    budget: u64,
    tests: Vec<String>,
    models: Vec<Approach>,
    steps: impl Fn(&str, Approach) -> Vec<Option<u64>>,
) -> Table1Picture {
    Table1Picture {
        title: format!("Table 1: environment steps to the requirement in the test arenas, {}", seeds(n_seeds)),
        steps: tests.iter().map(|test| models.iter().map(|&model| steps(test, model)).collect()).collect(),
        tests,
        models,
        budget,
    }
}

/// Fig. 8 as a picture: one panel, the test arena `test` over `budget` steps, a line per
/// approach of [`TRANSFER_APPROACHES`]; `runs` are `(approach, episodes)`, other approaches
/// left out. `reproduce transfer` draws it from its results, `lfrl plot` from
/// `curves-transfer.csv`.
pub fn transfer_picture<'a>(
    test: &str,
    requirement: Option<f32>,
    budget: u64,
    n_seeds: usize,
    runs: impl IntoIterator<Item = (Approach, &'a [(u64, f32)])>,
) -> CurvesPicture<'a> {
    CurvesPicture::experiment(
        format!("Transfer into {test} (Fig. 8): episode return against environment steps, {}", seeds(n_seeds)),
        lines(&TRANSFER_APPROACHES),
        vec![Panel { arena: test.to_string(), requirement, budget, metric: None }],
        runs.into_iter()
            .filter_map(|(approach, episodes)| {
                let line = TRANSFER_APPROACHES.iter().position(|a| a.0 == approach)?;
                Some(Run { approach: line, panel: 0, episodes })
            })
            .collect(),
    )
}
