//! Minimal line plots as PNG (the workspace has no plotting crate): stacked panels, each with
//! series drawn as coloured polylines on white, every panel scaled to its own data range. No
//! text: the report's caption names the colours.

use image::{Rgb, RgbImage};

/// One series: values at x = 0, 1, 2, ... and a colour.
pub struct Series<'a> {
    pub values: &'a [f64],
    pub rgb: [u8; 3],
}

pub const GRAY: [u8; 3] = [170, 170, 170];
pub const COLOURS: [[u8; 3]; 5] = [
    [31, 119, 180],
    [214, 39, 40],
    [44, 160, 44],
    [148, 103, 189],
    [255, 127, 14],
];

fn line(img: &mut RgbImage, (x0, y0): (i64, i64), (x1, y1): (i64, i64), c: Rgb<u8>) {
    // Bresenham, two pixels thick vertically.
    let (dx, dy) = ((x1 - x0).abs(), -(y1 - y0).abs());
    let (sx, sy) = (if x0 < x1 { 1 } else { -1 }, if y0 < y1 { 1 } else { -1 });
    let (mut x, mut y, mut err) = (x0, y0, dx + dy);
    loop {
        for yy in [y, y + 1] {
            if x >= 0 && yy >= 0 && (x as u32) < img.width() && (yy as u32) < img.height() {
                img.put_pixel(x as u32, yy as u32, c);
            }
        }
        if x == x1 && y == y1 {
            break;
        }
        let e2 = 2 * err;
        if e2 >= dy {
            err += dy;
            x += sx;
        }
        if e2 <= dx {
            err += dx;
            y += sy;
        }
    }
}

/// Renders stacked panels of `width` x `panel_height` pixels.
pub fn render(panels: &[Vec<Series<'_>>], width: u32, panel_height: u32) -> RgbImage {
    let mut img = RgbImage::from_pixel(
        width,
        panel_height * panels.len().max(1) as u32,
        Rgb([255, 255, 255]),
    );
    let margin = 8.0;
    for (p, series) in panels.iter().enumerate() {
        let top = p as f64 * panel_height as f64;
        // Panel frame.
        for x in 0..width {
            for y in [top as u32, top as u32 + panel_height - 1] {
                img.put_pixel(x, y.min(img.height() - 1), Rgb([220, 220, 220]));
            }
        }
        let finite = series
            .iter()
            .flat_map(|s| s.values.iter().copied())
            .filter(|v| v.is_finite());
        let (lo, hi) = finite.fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), v| {
            (a.min(v), b.max(v))
        });
        if !(lo.is_finite() && hi.is_finite()) {
            continue;
        }
        let span = (hi - lo).max(1e-9);
        let n = series.iter().map(|s| s.values.len()).max().unwrap_or(0).max(2);
        let to_px = |i: usize, v: f64| {
            let x = margin + (width as f64 - 2.0 * margin) * i as f64 / (n - 1) as f64;
            let y = top + margin + (panel_height as f64 - 2.0 * margin) * (1.0 - (v - lo) / span);
            (x.round() as i64, y.round() as i64)
        };
        for s in series {
            for i in 1..s.values.len() {
                let (a, b) = (s.values[i - 1], s.values[i]);
                if a.is_finite() && b.is_finite() {
                    line(&mut img, to_px(i - 1, a), to_px(i, b), Rgb(s.rgb));
                }
            }
        }
    }
    img
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn draws_each_series_in_its_colour_inside_its_panel() {
        let a = [0.0, 1.0, 2.0, 3.0];
        let b = [3.0, 2.0, 1.0, 0.0];
        let img = render(
            &[
                vec![Series {
                    values: &a,
                    rgb: COLOURS[0],
                }],
                vec![
                    Series {
                        values: &b,
                        rgb: COLOURS[1],
                    },
                    Series {
                        values: &[f64::NAN],
                        rgb: GRAY,
                    },
                ],
            ],
            100,
            50,
        );
        assert_eq!((img.width(), img.height()), (100, 100));
        let count = |c: [u8; 3], rows: std::ops::Range<u32>| {
            rows.flat_map(|y| (0..100).map(move |x| (x, y)))
                .filter(|&(x, y)| img.get_pixel(x, y).0 == c)
                .count()
        };
        assert!(count(COLOURS[0], 0..50) > 50 && count(COLOURS[0], 50..100) == 0);
        assert!(count(COLOURS[1], 50..100) > 50 && count(COLOURS[1], 0..50) == 0);
    }
}
