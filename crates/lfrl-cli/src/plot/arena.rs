//! An arena seen from above: [`lfrl_render::ArenaPicture`] (the one drawing of an arena, shared
//! with the Python package's frames) as a [`Picture`] of the CLI.

use anyhow::Result;
use lfrl_render::ArenaPicture;
use plotters::coord::Shift;
use plotters::prelude::*;

use super::Picture;

impl Picture for ArenaPicture<'_> {
    fn size(&self) -> (u32, u32) {
        ArenaPicture::size(self)
    }

    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> Result<()> {
        Ok(ArenaPicture::draw(self, root)?)
    }
}
