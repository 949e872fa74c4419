//! `pepper sim ...`: datasets, sequences and snapshots of the simulated field, written with
//! ground truth for evaluation. The lead wires [`SimCommand`] into the `pepper` CLI.

use crate::camera::CameraModel;
use crate::math::{self, Pose};
use crate::noise::DepthNoise;
use crate::render::Renderer;
use crate::truth::{self, FrameTruth, FruitTruth};
use crate::wind::mix64;
use crate::world::{OcclusionLevel, World, WorldSpec};
use anyhow::{bail, Context, Result};
use clap::{Subcommand, ValueEnum};
use pepper_config::{Config, Lighting};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::Serialize;
use std::io::Write;
use std::path::{Path, PathBuf};

#[derive(Debug, Clone, Subcommand)]
pub enum SimCommand {
    /// A YOLO detection dataset of the calyx-pericarp junction (class `Stem`), split 7:2:1
    /// into train, test and val as in the paper, balanced over occlusion level, light and
    /// viewpoint, with a ground-truth JSON per image.
    Dataset {
        #[arg(long)]
        out: PathBuf,
        #[arg(long, default_value_t = 1000)]
        images: u32,
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// Image format (the paper saved JPG).
        #[arg(long, value_enum, default_value_t = ImageFormat::Jpg)]
        format: ImageFormat,
    },
    /// A tracking sequence from the fixed initial pose with breeze: color PNGs, 16-bit depth
    /// PNGs, intrinsics JSON (RealSense names) and MOTChallenge ground truth in gt/gt.txt.
    Sequence {
        #[arg(long)]
        out: PathBuf,
        #[arg(long, default_value_t = 300)]
        frames: u32,
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// Take `[sim]`, `[arm]` and `[camera]` settings from this config file.
        #[arg(long)]
        config: Option<PathBuf>,
        /// Turn on gusts (stronger, intermittent sway).
        #[arg(long)]
        gusts: bool,
    },
    /// One view of the field: color, colorized depth and the ground-truth boxes drawn.
    Snapshot {
        #[arg(long, default_value_t = 1)]
        seed: u64,
        #[arg(long)]
        out: PathBuf,
        #[arg(long)]
        config: Option<PathBuf>,
        #[arg(long, value_enum, default_value_t = ImageFormat::Png)]
        format: ImageFormat,
    },
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum ImageFormat {
    Png,
    Jpg,
}

impl ImageFormat {
    fn ext(self) -> &'static str {
        match self {
            Self::Png => "png",
            Self::Jpg => "jpg",
        }
    }
}

pub fn run_sim_command(cmd: SimCommand) -> Result<()> {
    match cmd {
        SimCommand::Dataset {
            out,
            images,
            seed,
            format,
        } => {
            let summary = write_dataset(&out, images, seed, format, &mut progress_bar())?;
            eprintln!(
                "dataset: {} images in {}, {} labels; {:?}",
                summary.images,
                out.display(),
                summary.labels,
                summary.level_counts
            );
            Ok(())
        }
        SimCommand::Sequence {
            out,
            frames,
            seed,
            config,
            gusts,
        } => {
            let cfg = load_config(config.as_deref(), seed)?;
            let mut cfg = cfg;
            cfg.sim.gusts |= gusts;
            write_sequence(&out, frames, &cfg, &mut progress_bar())?;
            eprintln!("sequence: {frames} frames in {}", out.display());
            Ok(())
        }
        SimCommand::Snapshot {
            seed,
            out,
            config,
            format,
        } => {
            let cfg = load_config(config.as_deref(), seed)?;
            let t = write_snapshot(&out, &cfg, format)?;
            eprintln!(
                "snapshot: {} fruit in view, written to {}",
                t.fruits.len(),
                out.display()
            );
            Ok(())
        }
    }
}

/// A progress bar (plain lines when stderr is not a terminal), made at the first report, when
/// the total is known; finished at the last.
fn progress_bar() -> impl FnMut(u32, u32, &str) {
    let mut bar: Option<pepper_report::Progress> = None;
    let mut shown = 0u32;
    move |done, total, what| {
        let b = bar.get_or_insert_with(|| pepper_report::Progress::new(what, Some(u64::from(total))));
        b.inc(u64::from(done.saturating_sub(shown)));
        shown = done;
        if done >= total {
            b.finish();
        }
    }
}

/// The configuration a command runs with: the file's or the defaults, with the seed given.
pub fn load_config(path: Option<&Path>, seed: u64) -> Result<Config> {
    let mut cfg = match path {
        Some(p) => pepper_config::load(p).with_context(|| format!("loading {}", p.display()))?,
        None => Config::default(),
    };
    cfg.sim.seed = seed;
    Ok(cfg)
}

fn create_dir(p: &Path) -> Result<()> {
    std::fs::create_dir_all(p).with_context(|| format!("creating {}", p.display()))
}

fn write_json(path: &Path, value: &impl Serialize) -> Result<()> {
    let text = serde_json::to_string_pretty(value)?;
    std::fs::write(path, text).with_context(|| format!("writing {}", path.display()))
}

fn save_rgb(path: &Path, w: u32, h: u32, rgb: &[u8], format: ImageFormat) -> Result<()> {
    let img = image::RgbImage::from_raw(w, h, rgb.to_vec()).context("image buffer size")?;
    match format {
        ImageFormat::Png => img.save_with_format(path, image::ImageFormat::Png),
        ImageFormat::Jpg => {
            let file = std::fs::File::create(path).with_context(|| format!("creating {}", path.display()))?;
            let mut enc =
                image::codecs::jpeg::JpegEncoder::new_with_quality(std::io::BufWriter::new(file), 92);
            enc.encode_image(&img)
        }
    }
    .with_context(|| format!("writing {}", path.display()))
}

fn save_depth16(path: &Path, w: u32, h: u32, z16_le: &[u8]) -> Result<()> {
    let px: Vec<u16> = z16_le
        .chunks_exact(2)
        .map(|c| u16::from_le_bytes([c[0], c[1]]))
        .collect();
    let img =
        image::ImageBuffer::<image::Luma<u16>, Vec<u16>>::from_raw(w, h, px).context("depth buffer size")?;
    img.save_with_format(path, image::ImageFormat::Png)
        .with_context(|| format!("writing {}", path.display()))
}

/// A rendered frame: color, noisy Z16 depth and its ground truth.
pub struct RenderedFrame {
    pub color: Vec<u8>,
    pub depth_z16: Vec<u8>,
    pub truth: FrameTruth,
}

/// Renders a world and its sensor model frame after frame (used by the commands and the
/// capture backend's tests).
pub struct SimCamera {
    pub renderer: Renderer,
    pub noise: DepthNoise,
}

impl SimCamera {
    pub fn new(camera: CameraModel, cfg: &pepper_config::SimConfig) -> Self {
        let mut renderer = Renderer::new(camera);
        renderer.set_color_noise(cfg.color_noise_std as f32, mix64(cfg.seed ^ 0xC0));
        Self {
            renderer,
            noise: DepthNoise::new(cfg.depth_noise.clone(), mix64(cfg.seed ^ 0xD0)),
        }
    }

    /// Renders the world at its state's time from the true camera pose into the buffers.
    pub fn render_into(&mut self, world: &World, color: &mut [u8], depth_z16: &mut [u8]) {
        let pose = world.state.base_T_camera();
        self.renderer.render(world, &pose, world.state.time_s, color);
        let (w, h) = (self.renderer.width(), self.renderer.height());
        self.noise.apply(
            &self.renderer.inv_z,
            &self.renderer.ids,
            &self.renderer.spec,
            w,
            h,
            depth_z16,
        );
    }

    /// Ground truth of the last render.
    pub fn truth(&self, world: &World, frame: u64) -> FrameTruth {
        let pose = world.state.base_T_camera();
        truth::frame_truth(world, &self.renderer, &pose, world.state.time_s, frame)
    }

    pub fn frame(&mut self, world: &World, frame: u64) -> RenderedFrame {
        let n = self.renderer.width() * self.renderer.height();
        let mut color = vec![0u8; n * 3];
        let mut depth_z16 = vec![0u8; n * 2];
        self.render_into(world, &mut color, &mut depth_z16);
        let truth = self.truth(world, frame);
        RenderedFrame {
            color,
            depth_z16,
            truth,
        }
    }
}

// ---------------------------------------------------------------- snapshot

/// Turbo-like colormap for depth (near red, far blue; no depth black).
pub fn colorize_depth(z16_le: &[u8], near_mm: f32, far_mm: f32) -> Vec<u8> {
    let mut out = Vec::with_capacity(z16_le.len() / 2 * 3);
    for c in z16_le.chunks_exact(2) {
        let z = u16::from_le_bytes([c[0], c[1]]) as f32;
        if z == 0.0 {
            out.extend_from_slice(&[0, 0, 0]);
            continue;
        }
        let t = ((z - near_mm) / (far_mm - near_mm)).clamp(0.0, 1.0);
        // Piecewise-linear red -> yellow -> green -> cyan -> blue.
        let stops: [[f32; 3]; 5] = [
            [230.0, 30.0, 30.0],
            [240.0, 220.0, 40.0],
            [60.0, 200.0, 60.0],
            [40.0, 200.0, 220.0],
            [40.0, 60.0, 200.0],
        ];
        let x = t * 4.0;
        let k = (x.floor() as usize).min(3);
        let f = x - k as f32;
        for (a, b) in stops[k].iter().zip(&stops[k + 1]) {
            out.push((a + (b - a) * f) as u8);
        }
    }
    out
}

/// Box outline color per occlusion level: none green, light yellow, moderate orange, heavy red.
pub fn level_color(l: OcclusionLevel) -> [u8; 3] {
    match l {
        OcclusionLevel::None => [40, 255, 40],
        OcclusionLevel::Light => [255, 255, 40],
        OcclusionLevel::Moderate => [255, 150, 20],
        OcclusionLevel::Heavy => [255, 30, 30],
    }
}

/// Draws a 2-px rectangle outline into an RGB image.
pub fn draw_box(rgb: &mut [u8], w: usize, h: usize, b: &[f64; 4], color: [u8; 3]) {
    let x0 = b[0].round().clamp(0.0, w as f64 - 1.0) as usize;
    let y0 = b[1].round().clamp(0.0, h as f64 - 1.0) as usize;
    let x1 = b[2].round().clamp(0.0, w as f64 - 1.0) as usize;
    let y1 = b[3].round().clamp(0.0, h as f64 - 1.0) as usize;
    let mut put = |x: usize, y: usize| {
        let i = (y * w + x) * 3;
        rgb[i..i + 3].copy_from_slice(&color);
    };
    for t in 0..2 {
        for x in x0..=x1 {
            put(x, (y0 + t).min(h - 1));
            put(x, y1.saturating_sub(t));
        }
        for y in y0..=y1 {
            put((x0 + t).min(w - 1), y);
            put(x1.saturating_sub(t), y);
        }
    }
}

/// Writes `color.*`, `depth_color.*`, `depth16.png`, `boxes.*` and `truth.json`.
pub fn write_snapshot(out: &Path, cfg: &Config, format: ImageFormat) -> Result<FrameTruth> {
    create_dir(out)?;
    let world = World::from_config(cfg)?;
    let mut cam = SimCamera::new(WorldSpec::from_config(cfg)?.camera, &cfg.sim);
    let f = cam.frame(&world, 0);
    let (w, h) = (cam.renderer.width(), cam.renderer.height());
    let ext = format.ext();
    save_rgb(
        &out.join(format!("color.{ext}")),
        w as u32,
        h as u32,
        &f.color,
        format,
    )?;
    save_rgb(
        &out.join(format!("depth_color.{ext}")),
        w as u32,
        h as u32,
        &colorize_depth(&f.depth_z16, 300.0, 1500.0),
        format,
    )?;
    save_depth16(&out.join("depth16.png"), w as u32, h as u32, &f.depth_z16)?;
    let mut boxed = f.color.clone();
    for ft in &f.truth.fruits {
        draw_box(&mut boxed, w, h, &ft.box_px, level_color(ft.occlusion_level));
    }
    save_rgb(
        &out.join(format!("boxes.{ext}")),
        w as u32,
        h as u32,
        &boxed,
        format,
    )?;
    write_json(&out.join("truth.json"), &f.truth)?;
    Ok(f.truth)
}

// ---------------------------------------------------------------- sequence

/// RealSense-style intrinsics (field names of `rs2_intrinsics` / pyrealsense2).
#[derive(Debug, Clone, Serialize)]
pub struct IntrinsicsJson {
    pub width: u32,
    pub height: u32,
    pub ppx: f64,
    pub ppy: f64,
    pub fx: f64,
    pub fy: f64,
    /// "brown_conrady": coeffs map ideal normalised coordinates to observed ones (OpenCV).
    pub model: String,
    pub coeffs: [f64; 5],
    pub depth_scale: f64,
    pub fps: u32,
    pub depth_aligned_to_color: bool,
}

impl IntrinsicsJson {
    pub fn from_camera(c: &CameraModel, fps: u32) -> Self {
        Self {
            width: c.width,
            height: c.height,
            ppx: c.cx,
            ppy: c.cy,
            fx: c.fx,
            fy: c.fy,
            model: "brown_conrady".into(),
            coeffs: c.coeffs,
            depth_scale: 0.001,
            fps,
            depth_aligned_to_color: true,
        }
    }
}

/// One MOTChallenge line: frame and id 1-based, box left/top 1-based pixel coordinates.
pub fn mot_line(frame: u64, t: &FruitTruth) -> String {
    let b = t.box_px;
    format!(
        "{},{},{:.2},{:.2},{:.2},{:.2},1,1,{:.3}",
        frame,
        t.fruit_id,
        b[0] + 0.5,
        b[1] + 0.5,
        b[2] - b[0] + 1.0,
        b[3] - b[1] + 1.0,
        t.visibility
    )
}

pub fn write_sequence(
    out: &Path,
    frames: u32,
    cfg: &Config,
    progress: &mut dyn FnMut(u32, u32, &str),
) -> Result<()> {
    if frames == 0 {
        bail!("--frames must be at least 1");
    }
    for d in ["color", "depth", "gt"] {
        create_dir(&out.join(d))?;
    }
    let mut world = World::from_config(cfg)?;
    let spec = WorldSpec::from_config(cfg)?;
    let mut cam = SimCamera::new(spec.camera, &cfg.sim);
    let fps = cfg.camera.fps.max(1);
    let (w, h) = (spec.camera.width, spec.camera.height);
    write_json(
        &out.join("intrinsics.json"),
        &IntrinsicsJson::from_camera(&spec.camera, fps),
    )?;
    std::fs::write(
        out.join("seqinfo.ini"),
        format!("[Sequence]\nname=pepper-sim-seed{}\nimDir=color\nframeRate={fps}\nseqLength={frames}\nimWidth={w}\nimHeight={h}\nimExt=.png\n", cfg.sim.seed),
    )?;
    let gt_path = out.join("gt").join("gt.txt");
    let mut gt = std::io::BufWriter::new(
        std::fs::File::create(&gt_path).with_context(|| format!("creating {}", gt_path.display()))?,
    );
    let jl_path = out.join("gt").join("truth.jsonl");
    let mut jl = std::io::BufWriter::new(
        std::fs::File::create(&jl_path).with_context(|| format!("creating {}", jl_path.display()))?,
    );
    let n = w as usize * h as usize;
    let mut color = vec![0u8; n * 3];
    let mut depth = vec![0u8; n * 2];
    for k in 0..frames {
        world.state.time_s = k as f64 / fps as f64;
        cam.render_into(&world, &mut color, &mut depth);
        let frame = k as u64 + 1;
        let t = cam.truth(&world, frame);
        let name = format!("{frame:06}.png");
        save_rgb(&out.join("color").join(&name), w, h, &color, ImageFormat::Png)?;
        save_depth16(&out.join("depth").join(&name), w, h, &depth)?;
        for ft in &t.fruits {
            writeln!(gt, "{}", mot_line(frame, ft))?;
        }
        writeln!(jl, "{}", serde_json::to_string(&t)?)?;
        progress(k + 1, frames, "sequence frames");
    }
    gt.flush()?;
    jl.flush()?;
    Ok(())
}

// ---------------------------------------------------------------- dataset

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Viewpoint {
    /// Camera level with the plant.
    Eye,
    /// From below, looking up about 15 degrees.
    Up,
    /// From above, looking down about 15 degrees.
    Down,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Split {
    Train,
    Val,
    Test,
}

impl Split {
    /// Paper 2.3: training, testing and validation at 7:2:1, dealt in blocks of ten.
    pub fn of(index: u32) -> Self {
        match index % 10 {
            0..=6 => Self::Train,
            7 | 8 => Self::Test,
            _ => Self::Val,
        }
    }
    fn dir(self) -> &'static str {
        match self {
            Self::Train => "train",
            Self::Val => "val",
            Self::Test => "test",
        }
    }
}

/// Ground truth of one dataset image.
#[derive(Debug, Clone, Serialize)]
pub struct ImageTruth {
    pub image: String,
    pub split: Split,
    pub lighting: Lighting,
    pub viewpoint: Viewpoint,
    pub world_seed: u64,
    pub time_s: f64,
    pub base_T_camera: [f64; 16],
    pub fruits: Vec<LabeledFruit>,
}

#[derive(Debug, Clone, Serialize)]
pub struct LabeledFruit {
    /// Written to the YOLO label file (visible enough and inside the image).
    pub labeled: bool,
    /// YOLO box: centre x, centre y, width, height, normalised to the image.
    pub yolo: [f64; 4],
    #[serde(flatten)]
    pub truth: FruitTruth,
}

#[derive(Debug, Clone, Default, Serialize)]
pub struct DatasetSummary {
    pub images: u32,
    pub labels: u32,
    /// Labeled junctions per measured occlusion level (none, light, moderate, heavy).
    pub level_counts: [u32; 4],
    pub level_counts_by_split: std::collections::BTreeMap<String, [u32; 4]>,
    pub images_by_lighting: std::collections::BTreeMap<String, u32>,
    pub images_by_viewpoint: std::collections::BTreeMap<String, u32>,
    pub image_format: String,
    pub split_ratio_train_test_val: [u32; 3],
}

/// A labeled junction must be mostly inside the image and not wholly hidden.
pub fn is_labeled(t: &FruitTruth) -> bool {
    t.in_image_fraction >= 0.6 && t.occlusion_fraction < 0.95
}

/// YOLO box of a truth box (pixel centres to pixel edges, normalised).
pub fn yolo_box(b: &[f64; 4], w: u32, h: u32) -> [f64; 4] {
    let (x0, y0, x1, y1) = (b[0] - 0.5, b[1] - 0.5, b[2] + 0.5, b[3] + 0.5);
    [
        (x0 + x1) / 2.0 / w as f64,
        (y0 + y1) / 2.0 / h as f64,
        (x1 - x0) / w as f64,
        (y1 - y0) / h as f64,
    ]
}

/// The camera pose of a dataset view: the initial pose turned by a few degrees (the paper
/// turned the plants in 10-degree steps) and tilted for eye-level, upward or downward shots.
pub fn dataset_view(base: &Pose, view: Viewpoint, rng: &mut impl Rng) -> Pose {
    let (pitch_deg, lift_mm): (f64, f64) = match view {
        Viewpoint::Eye => (rng.random_range(-4.0..4.0), rng.random_range(-30.0..30.0)),
        Viewpoint::Up => (rng.random_range(11.0..19.0), rng.random_range(-200.0..-120.0)),
        Viewpoint::Down => (rng.random_range(-19.0..-11.0), rng.random_range(120.0..200.0)),
    };
    let yaw: f64 = rng.random_range(-10.0f64..10.0).to_radians();
    let roll: f64 = rng.random_range(-2.0f64..2.0).to_radians();
    let fwd = base.rotate([0.0, 0.0, 1.0]);
    let right = math::normalize(math::cross(fwd, [0.0, 0.0, 1.0]));
    // Tilt about the camera's horizontal axis, turn about the vertical, roll about the view.
    let r_pitch = math::rot_axis(right, -pitch_deg.to_radians());
    let r_yaw = math::rot_z(yaw);
    let r = math::mat_mul(&r_yaw, &math::mat_mul(&r_pitch, &base.r));
    let r = math::mat_mul(&math::rot_axis(math::mat_vec(&r, [0.0, 0.0, 1.0]), roll), &r);
    let lateral: f64 = rng.random_range(-40.0..40.0);
    let t = math::add(
        base.t,
        math::add([0.0, 0.0, lift_mm], math::scale(right, lateral)),
    );
    Pose::new(r, t)
}

pub fn write_dataset(
    out: &Path,
    images: u32,
    seed: u64,
    format: ImageFormat,
    progress: &mut dyn FnMut(u32, u32, &str),
) -> Result<DatasetSummary> {
    if images == 0 {
        bail!("--images must be at least 1");
    }
    for s in ["train", "val", "test"] {
        create_dir(&out.join("images").join(s))?;
        create_dir(&out.join("labels").join(s))?;
        create_dir(&out.join("truth").join(s))?;
    }
    let base_cfg = Config::default();
    let tool_T_camera = Pose::from_matrix(&base_cfg.sim.tool_T_camera_true)?;
    let initial_camera = Pose::from_xyz_rxryrz_deg(base_cfg.arm.initial_pose).compose(&tool_T_camera);
    let camera = CameraModel::d435i_color(1280, 720, base_cfg.sim.distortion_coeffs);
    let lightings = [Lighting::Morning, Lighting::Noon, Lighting::Afternoon];
    let views = [Viewpoint::Eye, Viewpoint::Up, Viewpoint::Down];
    let mut summary = DatasetSummary {
        image_format: format.ext().into(),
        split_ratio_train_test_val: [7, 2, 1],
        ..Default::default()
    };
    let mut renderer_cache: Option<SimCamera> = None;
    for i in 0..images {
        let world_seed = mix64(seed ^ (i as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15));
        let mut rng = ChaCha8Rng::seed_from_u64(world_seed);
        let lighting = lightings[(i % 3) as usize];
        let view = views[((i / 3) % 3) as usize];
        let split = Split::of(i);
        let mut sim = base_cfg.sim.clone();
        sim.seed = world_seed;
        sim.lighting = lighting;
        sim.plants = rng.random_range(1..=3);
        sim.plants_per_row = sim.plants;
        sim.plant_spacing_m = rng.random_range(0.28..0.4);
        sim.wind_amplitude_mm = rng.random_range(1.0..5.0);
        let base_T_camera = dataset_view(&initial_camera, view, &mut rng);
        let spec = WorldSpec {
            sim: sim.clone(),
            camera,
            design_base_T_tool: base_T_camera.compose(&tool_T_camera.inverse()),
            tool_T_camera_true: tool_T_camera,
            vary_light: true,
        };
        let mut world =
            World::generate(spec).with_context(|| format!("generating the world of image {i}"))?;
        world.state.time_s = rng.random_range(0.0..30.0);
        let cam = renderer_cache.get_or_insert_with(|| SimCamera::new(camera, &sim));
        let f = cam.frame(&world, i as u64);
        let name = format!("sim_{seed}_{i:06}");
        let dir = split.dir();
        save_rgb(
            &out.join("images")
                .join(dir)
                .join(format!("{name}.{}", format.ext())),
            camera.width,
            camera.height,
            &f.color,
            format,
        )?;
        let mut label = String::new();
        let mut fruits = Vec::new();
        let by_split = summary
            .level_counts_by_split
            .entry(dir.to_string())
            .or_insert([0; 4]);
        for t in f.truth.fruits {
            let labeled = is_labeled(&t);
            let yolo = yolo_box(&t.box_px, camera.width, camera.height);
            if labeled {
                label.push_str(&format!(
                    "0 {:.6} {:.6} {:.6} {:.6}\n",
                    yolo[0], yolo[1], yolo[2], yolo[3]
                ));
                summary.labels += 1;
                summary.level_counts[t.occlusion_level.index()] += 1;
                by_split[t.occlusion_level.index()] += 1;
            }
            fruits.push(LabeledFruit {
                labeled,
                yolo,
                truth: t,
            });
        }
        std::fs::write(out.join("labels").join(dir).join(format!("{name}.txt")), label)?;
        let truth = ImageTruth {
            image: format!("images/{dir}/{name}.{}", format.ext()),
            split,
            lighting,
            viewpoint: view,
            world_seed,
            time_s: world.state.time_s,
            base_T_camera: base_T_camera.to_matrix(),
            fruits,
        };
        write_json(&out.join("truth").join(dir).join(format!("{name}.json")), &truth)?;
        *summary
            .images_by_lighting
            .entry(format!("{lighting:?}").to_lowercase())
            .or_insert(0) += 1;
        *summary
            .images_by_viewpoint
            .entry(format!("{view:?}").to_lowercase())
            .or_insert(0) += 1;
        summary.images += 1;
        progress(i + 1, images, "dataset images");
    }
    let abs = std::fs::canonicalize(out).unwrap_or_else(|_| out.to_path_buf());
    std::fs::write(
        out.join("data.yaml"),
        format!(
            "# Simulated green-pepper junctions (pepper sim dataset --seed {seed}).\n# Split train:test:val = 7:2:1 as in the paper.\npath: {}\ntrain: images/train\nval: images/val\ntest: images/test\nnc: 1\nnames:\n  0: Stem\n",
            abs.display()
        ),
    )?;
    write_json(&out.join("summary.json"), &summary)?;
    Ok(summary)
}
