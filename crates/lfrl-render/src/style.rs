//! One chart style for every picture (arenas, learning curves, Table 1): the font and its
//! sizes, the colours, the margins and the grid, declared once.

use plotters::prelude::*;

/// The font family every picture's text names (registered from the bundled DejaVu Sans).
pub const FONT: &str = "sans-serif";

/// The title line's text size, pixels (a long title shrinks to fit: `fitting_size`).
pub const TITLE_SIZE: u32 = 22;
/// An arena picture's title (`Arena env1`): the arena's name, larger than a sentence.
pub const HEADLINE_SIZE: u32 = 28;
/// Legend entries and the lines under a title.
pub const LEGEND_SIZE: u32 = 16;
/// The note under a legend, axis tick labels and small labels in a chart.
pub const NOTE_SIZE: u32 = 14;
/// Axis descriptions (`environment steps`) and an arena's facts beside its map.
pub const LABEL_SIZE: u32 = 15;
/// A panel's caption (the arena's name and its runs), and the test arenas under Table 1's bars.
pub const CAPTION_SIZE: u32 = 18;
/// The smallest text: counts over bars.
pub const SMALL_SIZE: u32 = 12;

/// The left margin of a picture's header (title, legend, note), pixels.
pub const MARGIN: i32 = 20;
/// Space around a chart, pixels.
pub const CHART_MARGIN: u32 = 12;
/// Space right of a chart (its last x label), pixels.
pub const CHART_MARGIN_RIGHT: u32 = 24;
/// A chart's x label band, pixels.
pub const X_LABEL_AREA: u32 = 44;
/// A chart's y label band, pixels: room for returns such as `-1200`.
pub const Y_LABEL_AREA: u32 = 70;
/// The y label band of a chart of step counts, pixels: room for `250000` (Table 1).
pub const WIDE_Y_LABEL_AREA: u32 = 80;

/// The grid: major lines, and the minor lines between them.
pub const GRID_BOLD: RGBColor = RGBColor(225, 225, 225);
/// Minor grid lines.
pub const GRID_LIGHT: RGBColor = RGBColor(245, 245, 245);

/// The blue of generic (non-fused) models in the experiment plots, and of moving obstacles.
pub const BLUE: RGBColor = RGBColor(31, 119, 180);
/// The red of LFRL (fused) models in the experiment plots, and of goals.
pub const RED: RGBColor = RGBColor(214, 39, 40);
/// Green: the start pose.
pub const GREEN: RGBColor = RGBColor(44, 160, 44);
/// Grey: training from scratch (Fig. 8's line, Table 1's bars), and what was not run.
pub const GREY: RGBColor = RGBColor(127, 127, 127);
/// Orange: the laser's reach.
pub const ORANGE: RGBColor = RGBColor(255, 127, 14);

/// The lines of `lfrl plot`, in order (matplotlib's `tab10`, whose colours stay apart for most
/// eyes and in print).
pub const PALETTE: [RGBColor; 10] = [
    BLUE,
    ORANGE,
    GREEN,
    RED,
    RGBColor(148, 103, 189),
    RGBColor(140, 86, 75),
    RGBColor(227, 119, 194),
    GREY,
    RGBColor(188, 189, 34),
    RGBColor(23, 190, 207),
];

/// Text in the bundled font at `size` pixels.
pub fn text(size: u32) -> TextStyle<'static> {
    (FONT, size).into_font().into()
}

/// The mesh of every chart: tick labels, axis descriptions and grid lines in the style.
pub fn mesh<'m, 'a, 'b, X, Y, DB>(
    mesh: &'m mut plotters::chart::MeshStyle<'a, 'b, X, Y, DB>,
) -> &'m mut plotters::chart::MeshStyle<'a, 'b, X, Y, DB>
where
    X: plotters::coord::ranged1d::Ranged,
    Y: plotters::coord::ranged1d::Ranged,
    DB: DrawingBackend,
{
    mesh.label_style(text(NOTE_SIZE))
        .axis_desc_style(text(LABEL_SIZE))
        .bold_line_style(GRID_BOLD)
        .light_line_style(GRID_LIGHT)
}
