//! The one font of every figure: DejaVu Sans (Bitstream Vera licence, free to embed), from the
//! `dejavu` crate, registered with plotters' ab_glyph backend on first use. SVG files name the
//! family `sans-serif`, which every viewer has.

use std::sync::OnceLock;

/// The family name figures ask for.
pub const FAMILY: &str = "sans-serif";

/// Registers the embedded font once; false only if the embedded bytes were not a font (a
/// broken build), in which case text is skipped and the figure still drawn.
pub fn ensure_registered() -> bool {
    static DONE: OnceLock<bool> = OnceLock::new();
    *DONE.get_or_init(|| {
        plotters::style::register_font(
            FAMILY,
            plotters::style::FontStyle::Normal,
            dejavu::sans::regular(),
        )
        .is_ok()
    })
}
