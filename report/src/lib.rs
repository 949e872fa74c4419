//! What a person reads off the robot's tools: figures with axes, units and legends (PNG and
//! SVG, with a font embedded in the binary so that no system font is needed), progress bars
//! for long commands, and detections drawn on images.
//!
//! Every figure the project writes goes through [`figures`]; every long command reports
//! through [`progress`].

pub mod annotate;
pub mod figures;
pub mod font;
pub mod progress;

pub use figures::{FigureError, Written};
pub use progress::Progress;
