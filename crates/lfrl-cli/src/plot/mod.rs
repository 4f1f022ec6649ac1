//! Pictures (PNG and SVG) drawn with plotters: arenas seen from above ([`arena`]), learning
//! curves ([`curves`]) and Table 1's steps to the requirement ([`table`]), in one chart style
//! ([`style`]); the experiments' pictures are built in [`experiments`]. Every picture is drawn
//! into memory through one generic function, so PNG and SVG show the same thing; text uses the
//! DejaVu Sans that lfrl-render bundles (`lfrl_render::register_fonts`), so a picture looks the
//! same on a machine without system fonts. The arena's drawing is lfrl-render's.

use std::path::Path;

use anyhow::{Result, anyhow, bail};
use plotters::coord::Shift;
use plotters::prelude::*;

pub use self::style::{PALETTE, text};
/// The one chart style of every picture (lfrl-render's, which draws the arenas).
pub use lfrl_render::style;

pub mod arena;
pub mod curves;
pub mod experiments;
pub mod table;

/// A picture file's format, from its extension.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Format {
    /// `.png`: an 8-bit RGB bitmap.
    Png,
    /// `.svg`: vector graphics.
    Svg,
}

impl Format {
    /// The format `path`'s extension names (case-insensitive); `what` names the flag in the error.
    pub fn from_path(what: &str, path: &Path) -> Result<Format> {
        let extension = path.extension().and_then(|e| e.to_str()).map(str::to_ascii_lowercase);
        match extension.as_deref() {
            Some("png") => Ok(Format::Png),
            Some("svg") => Ok(Format::Svg),
            Some(other) => bail!("{what} {}: unknown picture format .{other}; use .png or .svg", path.display()),
            None => bail!("{what} {}: no file extension; use .png or .svg", path.display()),
        }
    }
}

/// Something that draws itself on any plotters backend.
pub trait Picture {
    /// Width and height, pixels.
    fn size(&self) -> (u32, u32);
    /// Draw onto `root`, which covers the whole picture.
    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> Result<()>;
}

/// Draw `picture` into memory as a `format` file's bytes.
pub fn render(picture: &impl Picture, format: Format) -> Result<Vec<u8>> {
    lfrl_render::register_fonts();
    let (width, height) = picture.size();
    match format {
        Format::Png => {
            let mut rgb = vec![0u8; width as usize * height as usize * 3];
            {
                let root = BitMapBackend::with_buffer(&mut rgb, (width, height)).into_drawing_area();
                picture.draw(&root)?;
                root.present().map_err(drawing)?;
            }
            encode_png(&rgb, width, height)
        }
        Format::Svg => {
            let mut svg = String::new();
            {
                let root = SVGBackend::with_string(&mut svg, (width, height)).into_drawing_area();
                picture.draw(&root)?;
                root.present().map_err(drawing)?;
            }
            Ok(svg.into_bytes())
        }
    }
}

/// An 8-bit RGB buffer as PNG bytes.
fn encode_png(rgb: &[u8], width: u32, height: u32) -> Result<Vec<u8>> {
    let mut bytes = Vec::new();
    let mut encoder = png::Encoder::new(&mut bytes, width, height);
    encoder.set_color(png::ColorType::Rgb);
    encoder.set_depth(png::BitDepth::Eight);
    encoder.set_compression(png::Compression::Best);
    encoder.set_adaptive_filter(png::AdaptiveFilterType::Adaptive);
    let mut writer = encoder.write_header().map_err(|e| anyhow!("cannot encode PNG: {e}"))?;
    writer.write_image_data(rgb).map_err(|e| anyhow!("cannot encode PNG: {e}"))?;
    writer.finish().map_err(|e| anyhow!("cannot encode PNG: {e}"))?;
    Ok(bytes)
}

/// A plotters drawing error as an [`anyhow::Error`] (their error types are generic over the backend).
pub fn drawing<E: std::fmt::Display>(error: E) -> anyhow::Error {
    anyhow!("cannot draw the picture: {error}")
}

/// The largest text size up to `size` pixels (at least 10) at which `line` fits in `width`
/// pixels: a title that a long label would push past the picture's edge shrinks instead.
pub fn fitting_size(line: &str, size: u32, width: i32) -> u32 {
    let mut size = size;
    while size > 10 {
        match text(size).font.layout_box(line) {
            Ok(((x0, _), (x1, _))) if x1 - x0 > width => size -= 1,
            _ => break,
        }
    }
    size
}

/// The title line at the top left of `area`, a picture `width` pixels wide: in
/// [`style::TITLE_SIZE`], or smaller to fit ([`fitting_size`]).
pub fn draw_title<DB: DrawingBackend>(area: &DrawingArea<DB, Shift>, title: &str, width: u32) -> Result<()> {
    let size = fitting_size(title, style::TITLE_SIZE, width as i32 - 2 * style::MARGIN);
    area.draw(&Text::new(title.to_string(), (style::MARGIN, 12), text(size))).map_err(drawing)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_title_too_wide_for_the_picture_shrinks_to_fit() {
        lfrl_render::register_fonts();
        assert_eq!(fitting_size("Table 1", 22, 1200), 22);
        let long = "Lifelong learning (Fig. 6): episode return against environment steps, 3 seeds (partial: stopped by \
                    a signal after 12 of 14 rounds)";
        let size = fitting_size(long, 22, 1200);
        assert!((10..22).contains(&size), "{size}");
        let ((x0, _), (x1, _)) = text(size).font.layout_box(long).unwrap();
        assert!(x1 - x0 <= 1200);
        assert_eq!(fitting_size(&"x".repeat(10_000), 22, 100), 10, "never below 10 pixels");
    }
}
