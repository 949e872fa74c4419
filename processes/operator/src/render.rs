//! The live images of the operator page: the color frame reduced to the page's width with the
//! tracks drawn on it (box, id, state, 3D point), and the depth plane colorized. Plain code
//! over frame views and track lists; JPEG encoding through the `image` crate.

use pepper_shared_types::{FrameView, Track, TrackList, TrackState, TRACK_FLAG_HAS_SMOOTHED_POINT};

/// An RGB8 image, row-major.
#[derive(Debug, Clone, PartialEq)]
pub struct Rgb {
    pub width: u32,
    pub height: u32,
    pub data: Vec<u8>,
}

impl Rgb {
    pub fn new(width: u32, height: u32) -> Self {
        Self {
            width,
            height,
            data: vec![0; width as usize * height as usize * 3],
        }
    }

    pub fn pixel(&self, x: u32, y: u32) -> Option<[u8; 3]> {
        if x >= self.width || y >= self.height {
            return None;
        }
        let i = (y as usize * self.width as usize + x as usize) * 3;
        Some([self.data[i], self.data[i + 1], self.data[i + 2]])
    }

    /// Sets a pixel; coordinates outside the image are ignored (boxes may reach beyond it).
    pub fn put(&mut self, x: i64, y: i64, c: [u8; 3]) {
        if x < 0 || y < 0 || x >= self.width as i64 || y >= self.height as i64 {
            return;
        }
        let i = (y as usize * self.width as usize + x as usize) * 3;
        self.data[i..i + 3].copy_from_slice(&c);
    }

    pub fn fill_rect(&mut self, x0: i64, y0: i64, x1: i64, y1: i64, c: [u8; 3]) {
        let (x0, x1) = (x0.max(0), x1.min(self.width as i64 - 1));
        let (y0, y1) = (y0.max(0), y1.min(self.height as i64 - 1));
        for y in y0..=y1 {
            for x in x0..=x1 {
                self.put(x, y, c);
            }
        }
    }

    /// A rectangle outline `thickness` pixels wide, inside the given corners.
    pub fn draw_rect(&mut self, x0: i64, y0: i64, x1: i64, y1: i64, thickness: i64, c: [u8; 3]) {
        for t in 0..thickness {
            let (a, b, cc, d) = (x0 + t, y0 + t, x1 - t, y1 - t);
            if a > cc || b > d {
                break;
            }
            for x in a..=cc {
                self.put(x, b, c);
                self.put(x, d, c);
            }
            for y in b..=d {
                self.put(a, y, c);
                self.put(cc, y, c);
            }
        }
    }

    /// Text in the built-in 3x5 font, `scale` pixels per font pixel, on a dark backing box so
    /// it reads on any background. Returns the width drawn.
    pub fn draw_text(&mut self, x: i64, y: i64, text: &str, scale: i64, c: [u8; 3]) -> i64 {
        let n = text.chars().count() as i64;
        if n == 0 {
            return 0;
        }
        let w = n * 4 * scale + scale;
        self.fill_rect(x, y, x + w - 1, y + 7 * scale - 1, [0, 0, 0]);
        for (i, ch) in text.chars().enumerate() {
            let rows = glyph(ch);
            let gx = x + scale + i as i64 * 4 * scale;
            for (r, bits) in rows.iter().enumerate() {
                for col in 0..3 {
                    if bits & (0b100 >> col) != 0 {
                        let px = gx + col * scale;
                        let py = y + scale + r as i64 * scale;
                        self.fill_rect(px, py, px + scale - 1, py + scale - 1, c);
                    }
                }
            }
        }
        w
    }

    pub fn to_jpeg(&self, quality: u8) -> Result<Vec<u8>, String> {
        let mut out = Vec::with_capacity(self.data.len() / 8);
        let enc = image::codecs::jpeg::JpegEncoder::new_with_quality(&mut out, quality);
        image::ImageEncoder::write_image(
            enc,
            &self.data,
            self.width,
            self.height,
            image::ExtendedColorType::Rgb8,
        )
        .map_err(|e| e.to_string())?;
        Ok(out)
    }
}

/// The 3x5 font: five rows, three bits each (left bit high). Lower case draws as upper case;
/// characters without a glyph draw as a small box.
fn glyph(c: char) -> [u8; 5] {
    match c.to_ascii_uppercase() {
        '0' => [7, 5, 5, 5, 7],
        '1' => [2, 6, 2, 2, 7],
        '2' => [7, 1, 7, 4, 7],
        '3' => [7, 1, 7, 1, 7],
        '4' => [5, 5, 7, 1, 1],
        '5' => [7, 4, 7, 1, 7],
        '6' => [7, 4, 7, 5, 7],
        '7' => [7, 1, 1, 2, 2],
        '8' => [7, 5, 7, 5, 7],
        '9' => [7, 5, 7, 1, 7],
        'A' => [2, 5, 7, 5, 5],
        'B' => [6, 5, 6, 5, 6],
        'C' => [3, 4, 4, 4, 3],
        'D' => [6, 5, 5, 5, 6],
        'E' => [7, 4, 6, 4, 7],
        'F' => [7, 4, 6, 4, 4],
        'G' => [3, 4, 5, 5, 3],
        'H' => [5, 5, 7, 5, 5],
        'I' => [7, 2, 2, 2, 7],
        'J' => [1, 1, 1, 5, 2],
        'K' => [5, 5, 6, 5, 5],
        'L' => [4, 4, 4, 4, 7],
        'M' => [5, 7, 7, 5, 5],
        'N' => [6, 5, 5, 5, 5],
        'O' => [2, 5, 5, 5, 2],
        'P' => [6, 5, 6, 4, 4],
        'Q' => [2, 5, 5, 6, 3],
        'R' => [6, 5, 6, 5, 5],
        'S' => [3, 4, 2, 1, 6],
        'T' => [7, 2, 2, 2, 2],
        'U' => [5, 5, 5, 5, 7],
        'V' => [5, 5, 5, 5, 2],
        'W' => [5, 5, 7, 7, 5],
        'X' => [5, 5, 2, 5, 5],
        'Y' => [5, 5, 2, 2, 2],
        'Z' => [7, 1, 2, 4, 7],
        ' ' => [0, 0, 0, 0, 0],
        '#' => [5, 7, 5, 7, 5],
        ':' => [0, 2, 0, 2, 0],
        '.' => [0, 0, 0, 0, 2],
        '-' => [0, 0, 7, 0, 0],
        '/' => [1, 1, 2, 4, 4],
        '=' => [0, 7, 0, 7, 0],
        '%' => [5, 1, 2, 4, 5],
        _ => [7, 5, 5, 5, 7],
    }
}

/// How a track is shown.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum TrackLook {
    /// The harvest log has it picked.
    Picked,
    /// Frozen by planning (failed, retries exhausted, inherited): never attempted again.
    Frozen,
    /// Seen this frame with a stable 3D point: a candidate.
    Stable,
    /// Seen this frame, point not yet stable.
    Tracked,
    /// Not matched this frame, predicted.
    Missing,
}

impl TrackLook {
    pub fn of(track: &Track, picked: bool, frozen: bool) -> Self {
        if picked {
            TrackLook::Picked
        } else if frozen {
            TrackLook::Frozen
        } else if TrackState::from_u32(track.state) == Some(TrackState::Missing) {
            TrackLook::Missing
        } else if track.is_stable() {
            TrackLook::Stable
        } else {
            TrackLook::Tracked
        }
    }

    pub fn name(self) -> &'static str {
        match self {
            TrackLook::Picked => "picked",
            TrackLook::Frozen => "frozen",
            TrackLook::Stable => "stable",
            TrackLook::Tracked => "tracked",
            TrackLook::Missing => "missing",
        }
    }

    pub fn color(self) -> [u8; 3] {
        match self {
            TrackLook::Picked => [70, 150, 255],
            TrackLook::Frozen => [240, 70, 70],
            TrackLook::Stable => [40, 230, 60],
            TrackLook::Tracked => [250, 220, 0],
            TrackLook::Missing => [160, 160, 160],
        }
    }
}

/// Nearest-neighbour reduction of the color plane to `out_width` (aspect kept). Point sampling
/// reads one source pixel per output pixel: cheap, and sharp enough for a monitor.
pub fn reduce_color(view: &FrameView, out_width: u32) -> Rgb {
    let (w, h) = (view.header.color_width, view.header.color_height);
    let out_w = out_width.min(w).max(1);
    let out_h = ((h as u64 * out_w as u64) / w as u64).max(1) as u32;
    let mut img = Rgb::new(out_w, out_h);
    for y in 0..out_h {
        let sy = (y as u64 * h as u64 / out_h as u64) as usize;
        let src_row = &view.color_rgb8[sy * w as usize * 3..(sy + 1) * w as usize * 3];
        let dst_row = &mut img.data[y as usize * out_w as usize * 3..(y as usize + 1) * out_w as usize * 3];
        for x in 0..out_w as usize {
            let sx = x * w as usize / out_w as usize;
            dst_row[x * 3..x * 3 + 3].copy_from_slice(&src_row[sx * 3..sx * 3 + 3]);
        }
    }
    img
}

/// The depth plane reduced to `out_width` and colorized with turbo: near is red, far is blue, no
/// depth is black. The range adapts to the frame (2nd to 98th percentile of the valid depths),
/// so the plants stand out whatever the distance; [`draw_depth_scale`] adds the scale in mm.
/// Returns the image and the range in mm.
pub fn colorize_depth(view: &FrameView, out_width: u32) -> (Rgb, Option<(f64, f64)>) {
    let (w, h) = (view.header.depth_width, view.header.depth_height);
    let out_w = out_width.min(w).max(1);
    let out_h = ((h as u64 * out_w as u64) / w as u64).max(1) as u32;
    let scale_mm = view.header.depth_scale_m * 1000.0;
    let mut samples = vec![0u16; out_w as usize * out_h as usize];
    // Histogram in 10 mm bins up to 20 m for the percentiles (no sort of the samples).
    const BIN_MM: f64 = 10.0;
    const BINS: usize = 2000;
    let mut hist = vec![0u32; BINS];
    let mut valid = 0u32;
    for y in 0..out_h {
        let sy = (y as u64 * h as u64 / out_h as u64) as u32;
        for x in 0..out_w {
            let sx = (x as u64 * w as u64 / out_w as u64) as u32;
            let d = view.depth_units(sx, sy).unwrap_or(0);
            samples[(y * out_w + x) as usize] = d;
            if d != 0 {
                let bin = ((d as f64 * scale_mm / BIN_MM) as usize).min(BINS - 1);
                hist[bin] += 1;
                valid += 1;
            }
        }
    }
    let mut img = Rgb::new(out_w, out_h);
    if valid == 0 {
        return (img, None);
    }
    let percentile = |q: f64| {
        let target = (valid as f64 * q) as u32;
        let mut seen = 0u32;
        for (i, n) in hist.iter().enumerate() {
            seen += n;
            if seen > target {
                return i as f64 * BIN_MM;
            }
        }
        (BINS - 1) as f64 * BIN_MM
    };
    let near = percentile(0.02);
    let far = percentile(0.98).max(near + BIN_MM);
    for (i, d) in samples.iter().enumerate() {
        if *d == 0 {
            continue;
        }
        let t = ((*d as f64 * scale_mm - near) / (far - near)).clamp(0.0, 1.0);
        img.data[i * 3..i * 3 + 3].copy_from_slice(&turbo(1.0 - t));
    }
    (img, Some((near, far)))
}

/// Turbo (Anton Mikhailov, Google; Copyright 2019 Google LLC, Apache-2.0), the perceptual
/// rainbow of depth viewers: dark blue at 0 through green to dark red at 1, 256 entries
/// (taken from matplotlib's copy of the table, rounded to 8 bits).
pub const TURBO: [[u8; 3]; 256] = [
    [48, 18, 59],
    [50, 21, 67],
    [51, 24, 74],
    [52, 27, 81],
    [53, 30, 88],
    [54, 33, 95],
    [55, 36, 102],
    [56, 39, 109],
    [57, 42, 115],
    [58, 45, 121],
    [59, 47, 128],
    [60, 50, 134],
    [61, 53, 139],
    [62, 56, 145],
    [63, 59, 151],
    [63, 62, 156],
    [64, 64, 162],
    [65, 67, 167],
    [65, 70, 172],
    [66, 73, 177],
    [66, 75, 181],
    [67, 78, 186],
    [68, 81, 191],
    [68, 84, 195],
    [68, 86, 199],
    [69, 89, 203],
    [69, 92, 207],
    [69, 94, 211],
    [70, 97, 214],
    [70, 100, 218],
    [70, 102, 221],
    [70, 105, 224],
    [70, 107, 227],
    [71, 110, 230],
    [71, 113, 233],
    [71, 115, 235],
    [71, 118, 238],
    [71, 120, 240],
    [71, 123, 242],
    [70, 125, 244],
    [70, 128, 246],
    [70, 130, 248],
    [70, 133, 250],
    [70, 135, 251],
    [69, 138, 252],
    [69, 140, 253],
    [68, 143, 254],
    [67, 145, 254],
    [66, 148, 255],
    [65, 150, 255],
    [64, 153, 255],
    [62, 155, 254],
    [61, 158, 254],
    [59, 160, 253],
    [58, 163, 252],
    [56, 165, 251],
    [55, 168, 250],
    [53, 171, 248],
    [51, 173, 247],
    [49, 175, 245],
    [47, 178, 244],
    [46, 180, 242],
    [44, 183, 240],
    [42, 185, 238],
    [40, 188, 235],
    [39, 190, 233],
    [37, 192, 231],
    [35, 195, 228],
    [34, 197, 226],
    [32, 199, 223],
    [31, 201, 221],
    [30, 203, 218],
    [28, 205, 216],
    [27, 208, 213],
    [26, 210, 210],
    [26, 212, 208],
    [25, 213, 205],
    [24, 215, 202],
    [24, 217, 200],
    [24, 219, 197],
    [24, 221, 194],
    [24, 222, 192],
    [24, 224, 189],
    [25, 226, 187],
    [25, 227, 185],
    [26, 228, 182],
    [28, 230, 180],
    [29, 231, 178],
    [31, 233, 175],
    [32, 234, 172],
    [34, 235, 170],
    [37, 236, 167],
    [39, 238, 164],
    [42, 239, 161],
    [44, 240, 158],
    [47, 241, 155],
    [50, 242, 152],
    [53, 243, 148],
    [56, 244, 145],
    [60, 245, 142],
    [63, 246, 138],
    [67, 247, 135],
    [70, 248, 132],
    [74, 248, 128],
    [78, 249, 125],
    [82, 250, 122],
    [85, 250, 118],
    [89, 251, 115],
    [93, 252, 111],
    [97, 252, 108],
    [101, 253, 105],
    [105, 253, 102],
    [109, 254, 98],
    [113, 254, 95],
    [117, 254, 92],
    [121, 254, 89],
    [125, 255, 86],
    [128, 255, 83],
    [132, 255, 81],
    [136, 255, 78],
    [139, 255, 75],
    [143, 255, 73],
    [146, 255, 71],
    [150, 254, 68],
    [153, 254, 66],
    [156, 254, 64],
    [159, 253, 63],
    [161, 253, 61],
    [164, 252, 60],
    [167, 252, 58],
    [169, 251, 57],
    [172, 251, 56],
    [175, 250, 55],
    [177, 249, 54],
    [180, 248, 54],
    [183, 247, 53],
    [185, 246, 53],
    [188, 245, 52],
    [190, 244, 52],
    [193, 243, 52],
    [195, 241, 52],
    [198, 240, 52],
    [200, 239, 52],
    [203, 237, 52],
    [205, 236, 52],
    [208, 234, 52],
    [210, 233, 53],
    [212, 231, 53],
    [215, 229, 53],
    [217, 228, 54],
    [219, 226, 54],
    [221, 224, 55],
    [223, 223, 55],
    [225, 221, 55],
    [227, 219, 56],
    [229, 217, 56],
    [231, 215, 57],
    [233, 213, 57],
    [235, 211, 57],
    [236, 209, 58],
    [238, 207, 58],
    [239, 205, 58],
    [241, 203, 58],
    [242, 201, 58],
    [244, 199, 58],
    [245, 197, 58],
    [246, 195, 58],
    [247, 193, 58],
    [248, 190, 57],
    [249, 188, 57],
    [250, 186, 57],
    [251, 184, 56],
    [251, 182, 55],
    [252, 179, 54],
    [252, 177, 54],
    [253, 174, 53],
    [253, 172, 52],
    [254, 169, 51],
    [254, 167, 50],
    [254, 164, 49],
    [254, 161, 48],
    [254, 158, 47],
    [254, 155, 45],
    [254, 153, 44],
    [254, 150, 43],
    [254, 147, 42],
    [254, 144, 41],
    [253, 141, 39],
    [253, 138, 38],
    [252, 135, 37],
    [252, 132, 35],
    [251, 129, 34],
    [251, 126, 33],
    [250, 123, 31],
    [249, 120, 30],
    [249, 117, 29],
    [248, 114, 28],
    [247, 111, 26],
    [246, 108, 25],
    [245, 105, 24],
    [244, 102, 23],
    [243, 99, 21],
    [242, 96, 20],
    [241, 93, 19],
    [240, 91, 18],
    [239, 88, 17],
    [237, 85, 16],
    [236, 83, 15],
    [235, 80, 14],
    [234, 78, 13],
    [232, 75, 12],
    [231, 73, 12],
    [229, 71, 11],
    [228, 69, 10],
    [226, 67, 10],
    [225, 65, 9],
    [223, 63, 8],
    [221, 61, 8],
    [220, 59, 7],
    [218, 57, 7],
    [216, 55, 6],
    [214, 53, 6],
    [212, 51, 5],
    [210, 49, 5],
    [208, 47, 5],
    [206, 45, 4],
    [204, 43, 4],
    [202, 42, 4],
    [200, 40, 3],
    [197, 38, 3],
    [195, 37, 3],
    [193, 35, 2],
    [190, 33, 2],
    [188, 32, 2],
    [185, 30, 2],
    [183, 29, 2],
    [180, 27, 1],
    [178, 26, 1],
    [175, 24, 1],
    [172, 23, 1],
    [169, 22, 1],
    [167, 20, 1],
    [164, 19, 1],
    [161, 18, 1],
    [158, 16, 1],
    [155, 15, 1],
    [152, 14, 1],
    [149, 13, 1],
    [146, 11, 1],
    [142, 10, 1],
    [139, 9, 2],
    [136, 8, 2],
    [133, 7, 2],
    [129, 6, 2],
    [126, 5, 2],
    [122, 4, 3],
];

/// Turbo at `t` in 0..=1 (NaN reads as 0).
pub fn turbo(t: f64) -> [u8; 3] {
    let t = if t.is_finite() { t.clamp(0.0, 1.0) } else { 0.0 };
    TURBO[(t * 255.0).round() as usize]
}

/// Height added under the depth image for its scale.
pub const SCALE_BAR_HEIGHT_PX: u32 = 34;

/// Returns `img` with a scale bar under it: the colour ramp from `near_mm` (left, red) to
/// `far_mm` (right, blue) with ticks labelled in mm at both ends and in the middle.
pub fn draw_depth_scale(img: &mut Rgb, near_mm: f64, far_mm: f64) {
    let (w, h) = (img.width, img.height);
    let mut out = Rgb::new(w, h + SCALE_BAR_HEIGHT_PX);
    out.data[..img.data.len()].copy_from_slice(&img.data);
    out.fill_rect(
        0,
        h as i64,
        w as i64 - 1,
        (h + SCALE_BAR_HEIGHT_PX) as i64 - 1,
        [24, 24, 24],
    );
    let (x0, x1) = (8i64, w as i64 - 9);
    let (y0, y1) = (h as i64 + 4, h as i64 + 13);
    for x in x0..=x1 {
        let t = (x - x0) as f64 / (x1 - x0).max(1) as f64;
        let c = turbo(1.0 - t);
        for y in y0..=y1 {
            out.put(x, y, c);
        }
    }
    let label = |mm: f64| format!("{mm:.0} MM");
    let ticks = [
        (x0, near_mm),
        ((x0 + x1) / 2, (near_mm + far_mm) / 2.0),
        (x1, far_mm),
    ];
    for (i, (x, mm)) in ticks.iter().enumerate() {
        for y in y1 + 1..=y1 + 3 {
            out.put(*x, y, [230, 230, 230]);
        }
        let text = label(*mm);
        // 3x5 font at scale 2: 8 px per character plus the backing's margin.
        let tw = text.chars().count() as i64 * 8 + 2;
        let tx = match i {
            0 => x0,
            1 => x - tw / 2,
            _ => x1 - tw + 1,
        };
        out.draw_text(tx, y1 + 4, &text, 2, [230, 230, 230]);
    }
    *img = out;
}

/// Draws the tracks of `tracks` onto `img` (a reduction of a `color_width` x `color_height`
/// frame): box in the state's color, a label with the id (as [`pepper_shared_types::TrackId`]
/// prints it), the state and the depth, and a cross at the projected smoothed 3D point.
/// `look` decides each track's state from the harvest log.
pub fn draw_tracks(img: &mut Rgb, view: &FrameView, tracks: &TrackList, look: &dyn Fn(&Track) -> TrackLook) {
    let sx = img.width as f64 / view.header.color_width as f64;
    let sy = img.height as f64 / view.header.color_height as f64;
    let k = &view.header.color_intrinsics;
    for t in tracks.as_slice() {
        let l = look(t);
        let c = l.color();
        let b = &t.bbox;
        let (x0, y0) = ((b.x_min_px as f64 * sx) as i64, (b.y_min_px as f64 * sy) as i64);
        let (x1, y1) = ((b.x_max_px as f64 * sx) as i64, (b.y_max_px as f64 * sy) as i64);
        img.draw_rect(x0, y0, x1, y1, 2, c);
        let p = t.point_smoothed_camera_mm;
        let mut label = format!("#{} {}", pepper_shared_types::TrackId(t.track_id), l.name());
        if t.flags & TRACK_FLAG_HAS_SMOOTHED_POINT != 0 && p[2] > 1.0 {
            label.push_str(&format!(" Z{:.0}", p[2]));
            // The point projects through the color intrinsics (pinhole; distortion is small at
            // the monitor's resolution).
            let u = (k.fx_px * p[0] as f64 / p[2] as f64 + k.cx_px) * sx;
            let v = (k.fy_px * p[1] as f64 / p[2] as f64 + k.cy_px) * sy;
            if u.is_finite() && v.is_finite() && u.abs() < 1e6 && v.abs() < 1e6 {
                let (u, v) = (u as i64, v as i64);
                for d in -5..=5 {
                    img.put(u + d, v, [255, 255, 255]);
                    img.put(u, v + d, [255, 255, 255]);
                }
            }
        }
        let ly = if y0 >= 16 { y0 - 15 } else { y1 + 2 };
        img.draw_text(x0, ly, &label, 2, c);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use pepper_shared_types::{FrameHeader, PixelBox, FORMAT_VERSION, TRACK_FLAG_STABLE};

    fn header(w: u32, h: u32) -> FrameHeader {
        let mut hd = FrameHeader {
            format_version: FORMAT_VERSION,
            color_width: w,
            color_height: h,
            depth_width: w,
            depth_height: h,
            depth_scale_m: 0.001,
            ..Default::default()
        };
        hd.color_intrinsics.fx_px = 100.0;
        hd.color_intrinsics.fy_px = 100.0;
        hd.color_intrinsics.cx_px = w as f64 / 2.0;
        hd.color_intrinsics.cy_px = h as f64 / 2.0;
        hd.base_T_camera = pepper_shared_types::IDENTITY_TRANSFORM;
        hd
    }

    /// Color: red channel = x, green = y; depth: 500 mm left half, 1000 mm right, a hole at 0,0.
    fn payload(h: &FrameHeader) -> Vec<u8> {
        let mut p = vec![0u8; h.payload_bytes()];
        let (w, hh) = (h.color_width as usize, h.color_height as usize);
        for y in 0..hh {
            for x in 0..w {
                let i = (y * w + x) * 3;
                p[i] = x as u8;
                p[i + 1] = y as u8;
                let d: u16 = if x == 0 && y == 0 {
                    0
                } else if x < w / 2 {
                    500
                } else {
                    1000
                };
                let j = h.color_bytes() + (y * w + x) * 2;
                p[j..j + 2].copy_from_slice(&d.to_le_bytes());
            }
        }
        p
    }

    #[test]
    fn color_reduction_samples_the_right_pixels() {
        let h = header(200, 100);
        let p = payload(&h);
        let v = FrameView::new(&h, &p).expect("valid");
        let img = reduce_color(&v, 50);
        assert_eq!((img.width, img.height), (50, 25));
        assert_eq!(img.pixel(10, 5), Some([40, 20, 0]), "x*4, y*4");
        let same = reduce_color(&v, 4000);
        assert_eq!(same.width, 200, "never enlarged");
    }

    #[test]
    fn depth_is_colorized_in_turbo_near_red_far_blue_holes_black() {
        let h = header(200, 100);
        let p = payload(&h);
        let v = FrameView::new(&h, &p).expect("valid");
        let (img, range) = colorize_depth(&v, 100);
        let (near, far) = range.expect("valid depths");
        assert!(
            (near - 500.0).abs() <= 10.0 && (far - 1000.0).abs() <= 10.0,
            "{near} {far}"
        );
        assert_eq!(img.pixel(0, 0), Some([0, 0, 0]), "no depth is black");
        let left = img.pixel(10, 10).expect("in");
        let right = img.pixel(90, 10).expect("in");
        assert_eq!(left, turbo(1.0), "near is turbo's red end: {left:?}");
        assert_eq!(right, turbo(0.0), "far is turbo's blue end: {right:?}");
        assert!(left[0] > 100 && left[2] < 20 && right[2] > 50 && right[0] < 60);
    }

    #[test]
    fn tracks_are_drawn_in_their_state_color() {
        let h = header(200, 100);
        let p = payload(&h);
        let v = FrameView::new(&h, &p).expect("valid");
        let mut img = reduce_color(&v, 200);
        let mut list = TrackList::default();
        let mk = |id, x0: f32, flags| Track {
            track_id: id,
            bbox: PixelBox {
                x_min_px: x0,
                y_min_px: 40.0,
                x_max_px: x0 + 30.0,
                y_max_px: 80.0,
            },
            point_smoothed_camera_mm: [0.0, 0.0, 400.0],
            flags,
            ..Default::default()
        };
        list.push(mk(1, 10.0, TRACK_FLAG_STABLE | TRACK_FLAG_HAS_SMOOTHED_POINT));
        list.push(mk(2, 100.0, 0));
        draw_tracks(&mut img, &v, &list, &|t| TrackLook::of(t, false, t.track_id == 2));
        assert_eq!(
            img.pixel(10, 60),
            Some(TrackLook::Stable.color()),
            "left edge of track 1"
        );
        assert_eq!(
            img.pixel(100, 60),
            Some(TrackLook::Frozen.color()),
            "left edge of track 2"
        );
        assert_eq!(
            img.pixel(97, 50),
            Some([255, 255, 255]),
            "the 3D point (on the axis) is crossed at the image centre"
        );
        // The label sits above the box: some pixel of the label row has the state color.
        let label_row: Vec<_> = (10..80).filter_map(|x| img.pixel(x, 29)).collect();
        assert!(label_row.contains(&TrackLook::Stable.color()));
    }

    #[test]
    fn look_follows_log_then_state() {
        let mut t = Track {
            flags: TRACK_FLAG_STABLE,
            ..Default::default()
        };
        assert_eq!(TrackLook::of(&t, true, true), TrackLook::Picked);
        assert_eq!(TrackLook::of(&t, false, true), TrackLook::Frozen);
        assert_eq!(TrackLook::of(&t, false, false), TrackLook::Stable);
        t.flags = 0;
        assert_eq!(TrackLook::of(&t, false, false), TrackLook::Tracked);
        t.state = TrackState::Missing as u32;
        assert_eq!(TrackLook::of(&t, false, false), TrackLook::Missing);
    }

    #[test]
    fn text_and_boxes_clip_at_the_edges() {
        let mut img = Rgb::new(20, 10);
        img.draw_rect(-5, -5, 100, 100, 3, [1, 2, 3]);
        let w = img.draw_text(15, 8, "#12 stable z=400", 2, [9, 9, 9]);
        assert!(w > 0);
        assert_eq!(
            img.pixel(0, 5),
            Some([0, 0, 0]),
            "outline outside the image is clipped"
        );
        let jpeg = img.to_jpeg(80).expect("encode");
        assert_eq!(&jpeg[..2], &[0xff, 0xd8], "JPEG start of image");
    }

    #[test]
    fn turbo_runs_blue_green_red_and_the_scale_bar_is_labelled() {
        assert_eq!(turbo(0.0), [48, 18, 59]);
        assert_eq!(turbo(1.0), [122, 4, 3]);
        let mid = turbo(0.5);
        assert!(mid[1] > 200, "green in the middle: {mid:?}");
        assert_eq!(turbo(f64::NAN), turbo(0.0));
        // Perceptual: neighbouring entries never jump.
        for w in TURBO.windows(2) {
            let d: i32 = (0..3).map(|c| (w[0][c] as i32 - w[1][c] as i32).abs()).sum();
            assert!(d <= 24, "{w:?}");
        }
        let mut img = Rgb::new(200, 50);
        draw_depth_scale(&mut img, 400.0, 900.0);
        assert_eq!((img.width, img.height), (200, 50 + SCALE_BAR_HEIGHT_PX));
        assert_eq!(
            img.pixel(8, 55),
            Some(turbo(1.0)),
            "the ramp starts at near (red)"
        );
        assert_eq!(img.pixel(191, 55), Some(turbo(0.0)), "and ends at far (blue)");
        assert_eq!(
            img.pixel(100, 10),
            Some([0, 0, 0]),
            "the image itself is unchanged"
        );
        // Tick labels drawn under the ramp.
        let light = (0..200)
            .flat_map(|x| (68..80).map(move |y| (x, y)))
            .filter(|(x, y)| img.pixel(*x, *y) == Some([230, 230, 230]))
            .count();
        assert!(light > 60, "{light} label pixels");
    }
}
