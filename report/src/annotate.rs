//! Boxes with labels drawn onto an RGB8 image (the annotated images of `pepper detect`), with
//! the embedded font.

use crate::figures::PALETTE;
use crate::font::{ensure_registered, FAMILY};
use plotters::prelude::*;

/// One box to draw, in image pixels (edges), with its text.
#[derive(Debug, Clone, PartialEq)]
pub struct Labeled {
    pub x_min: f32,
    pub y_min: f32,
    pub x_max: f32,
    pub y_max: f32,
    pub text: String,
    /// Palette index (the class).
    pub colour: usize,
}

/// Draws the boxes and their labels onto a packed RGB8 image in place. Returns an error only
/// for a buffer that does not match the size.
pub fn draw_boxes(rgb8: &mut [u8], width: u32, height: u32, boxes: &[Labeled]) -> Result<(), String> {
    if rgb8.len() != width as usize * height as usize * 3 {
        return Err(format!(
            "a {width}x{height} RGB8 image needs {} bytes, got {}",
            width as usize * height as usize * 3,
            rgb8.len()
        ));
    }
    ensure_registered();
    let root = BitMapBackend::with_buffer(rgb8, (width, height)).into_drawing_area();
    let size = (height as f64 / 45.0).clamp(12.0, 28.0);
    let thick = ((height as f64 / 360.0).round() as u32).max(1);
    for b in boxes {
        let colour = PALETTE[b.colour % PALETTE.len()];
        let (x0, y0, x1, y1) = (b.x_min as i32, b.y_min as i32, b.x_max as i32, b.y_max as i32);
        root.draw(&Rectangle::new([(x0, y0), (x1, y1)], colour.stroke_width(thick)))
            .map_err(|e| e.to_string())?;
        let style = TextStyle::from((FAMILY, size).into_font()).color(&WHITE);
        let (tw, th) = root.estimate_text_size(&b.text, &style).unwrap_or((0, 0));
        // The label sits above the box, or inside it at the top edge of the image.
        let ty = if y0 - th as i32 - 4 >= 0 {
            y0 - th as i32 - 4
        } else {
            y0
        };
        root.draw(&Rectangle::new(
            [(x0, ty), (x0 + tw as i32 + 6, ty + th as i32 + 4)],
            colour.filled(),
        ))
        .map_err(|e| e.to_string())?;
        root.draw(&Text::new(b.text.clone(), (x0 + 3, ty + 2), style))
            .map_err(|e| e.to_string())?;
    }
    root.present().map_err(|e| e.to_string())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn boxes_and_labels_change_the_pixels_in_and_around_the_box_only() {
        let (w, h) = (200u32, 120u32);
        let mut img = vec![0u8; (w * h * 3) as usize];
        let b = Labeled {
            x_min: 50.0,
            y_min: 60.0,
            x_max: 120.0,
            y_max: 100.0,
            text: "Stem 0.91".into(),
            colour: 0,
        };
        draw_boxes(&mut img, w, h, &[b]).expect("draw");
        let px = |x: u32, y: u32| &img[((y * w + x) * 3) as usize..((y * w + x) * 3 + 3) as usize];
        assert_eq!(px(50, 80), &[31, 119, 180], "the left edge in the class colour");
        assert_eq!(px(85, 80), &[0, 0, 0], "the inside untouched");
        assert_eq!(px(5, 5), &[0, 0, 0], "far away untouched");
        // The label: a filled bar above the box with white text in it.
        let label_rows = (40..60).flat_map(|y| (50..110).map(move |x| (x, y)));
        assert!(label_rows.clone().any(|(x, y)| px(x, y) == [31, 119, 180]));
        assert!(label_rows
            .into_iter()
            .any(|(x, y)| px(x, y)[0] > 200 && px(x, y)[2] > 200));
        assert!(draw_boxes(&mut img[..10], w, h, &[]).is_err());
    }
}
