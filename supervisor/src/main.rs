//! `pepper`: the harvester's supervisor and command-line tool.

use clap::{Parser, Subcommand};
use pepper_config::DEFAULT_CONFIG_PATH;
use pepper_supervisor::supervise::{run, RunOptions};
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Duration;

#[derive(Parser)]
#[command(
    name = "pepper",
    version,
    about = "Green-pepper harvesting robot: supervisor and tools"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Start the process graph from a config and supervise it (Ctrl-C stops it cleanly).
    Run {
        #[arg(long, default_value = DEFAULT_CONFIG_PATH)]
        config: PathBuf,
        /// Stop after this many seconds (default: run until stopped).
        #[arg(long)]
        duration_s: Option<f64>,
    },
    /// Show the running supervisor's stages: pid, state, restarts, last exit reason.
    Status {
        #[arg(long, default_value = DEFAULT_CONFIG_PATH)]
        config: PathBuf,
        #[arg(long)]
        json: bool,
    },
    /// Every stage's statistics, live (or once with --json).
    Top {
        #[arg(long, default_value = DEFAULT_CONFIG_PATH)]
        config: PathBuf,
        #[arg(long)]
        json: bool,
    },
    /// End-effector bring-up: status, open MM, close, release, stop, ping, reset.
    Effector(pepper_hwio::cli::EffectorArgs),
    /// Arm bring-up: status, home, stop, reset, move X Y Z [RX RY RZ].
    Arm(pepper_hwio::cli::ArmArgs),
    /// Detect junctions offline in a folder of images or a .bag, like `yolo predict`: YOLO label
    /// files with confidences, a JSON summary, annotated images on request.
    Detect(pepper_supervisor::detect::DetectArgs),
    /// Track MOTChallenge detections offline (image plane), writing MOTChallenge results.
    Track(pepper_tracking::TrackArgs),
    /// The paper's experiments, regenerated as a report.
    Eval {
        #[command(subcommand)]
        command: EvalCommand,
    },
    /// Record the live RealSense camera into a .bag (runs `pepper-capture record`).
    Record {
        #[arg(long, default_value = DEFAULT_CONFIG_PATH)]
        config: PathBuf,
        #[arg(long)]
        out: PathBuf,
        #[arg(long, default_value_t = 10.0)]
        seconds: f64,
    },
    /// Fault test: kill stages at random moments (seeded) and print restart and arm-stop times,
    /// duplicate picks and lost harvest records.
    Chaos {
        #[arg(long, default_value = DEFAULT_CONFIG_PATH)]
        config: PathBuf,
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// How many blows (SIGKILLs, one SIGSTOP, the sim world when it is in the graph).
        #[arg(long, default_value_t = 10)]
        kills: u32,
        /// Quiet time between recovering from one blow and the next: min and max, ms.
        #[arg(long, default_value_t = 500)]
        min_gap_ms: u64,
        #[arg(long, default_value_t = 3000)]
        max_gap_ms: u64,
        /// How long a stage may take to be healthy again, s.
        #[arg(long, default_value_t = 60)]
        recover_timeout_s: u64,
        /// After the blows, wait this long for planning to finish the field and report whether
        /// it did (0: stop right after the blows).
        #[arg(long, default_value_t = 0)]
        finish_timeout_s: u64,
        #[arg(long)]
        json: bool,
        /// Write the restart and arm-stop histograms (PNG and SVG) into this folder.
        #[arg(long)]
        figures: Option<PathBuf>,
    },
    /// Configuration tools.
    Config {
        #[command(subcommand)]
        command: ConfigCommand,
    },
    /// Print the harvest log: one run's attempts as CSV or JSON (docs/planning.md).
    Log(pepper_planning::log_cli::LogArgs),
    /// Calibration tools.
    Calibrate {
        #[command(subcommand)]
        command: CalibrateCommand,
    },
    /// The simulated field: detection datasets, tracking sequences, snapshots.
    Sim {
        #[command(subcommand)]
        command: pepper_sim::cli::SimCommand,
    },
}

#[derive(Subcommand)]
enum CalibrateCommand {
    /// Eye-in-hand calibration (tool_T_camera) from pose pairs in OpenCV's names.
    HandEye(pepper_planning::hand_eye::HandEyeArgs),
    /// Write simulated pose pairs whose truth is a config's planning.tool_T_camera.
    Simulate(pepper_planning::hand_eye_sim::CalibrateSimArgs),
    /// Drive the (emulated) FR5 through calibration poses and record pose pairs.
    Collect(pepper_planning::hand_eye_collect::CollectArgs),
}

/// Runs a tool command: prints its error and exits 1 on failure.
fn tool(result: anyhow::Result<()>) -> ExitCode {
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("{e:#}");
            ExitCode::FAILURE
        }
    }
}

#[derive(Subcommand)]
enum EvalCommand {
    /// Tracking: the paper's Tables 3-6 and the 3D stage on synthetic sequences.
    Tracking(pepper_tracking::EvalTrackingArgs),
    /// Whole closed-loop harvests through every process: Table 7, Figure 17 and ablations.
    Harvest(EvalHarvestArgs),
    /// Redraw the figures (PNG and SVG) of an `eval harvest` report folder from its report.json.
    Figures {
        /// The report folder (with report.json).
        dir: PathBuf,
    },
}

#[derive(clap::Args)]
struct EvalHarvestArgs {
    /// Base config; every trial runs its graph with its own namespace, ports and files.
    #[arg(long, default_value = DEFAULT_CONFIG_PATH)]
    config: PathBuf,
    /// Report folder (report.md, report.json, success-by-level.png, trials/).
    #[arg(long, default_value = "eval-harvest")]
    out: PathBuf,
    /// First field seed; trials use seed, seed + 1, ...
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Fields (trials) per variant.
    #[arg(long, default_value_t = 10)]
    trials: u32,
    /// Plants per field.
    #[arg(long, default_value_t = 3)]
    plants: u32,
    /// Emulated arm and end-effector motion runs this many times faster than real.
    #[arg(long, default_value_t = 8.0)]
    time_scale: f64,
    /// Baseline only (no ablations).
    #[arg(long)]
    no_ablations: bool,
    /// Only these variants, comma-separated (e.g. baseline,paper_cycle), on the same seeds.
    #[arg(long, value_delimiter = ',')]
    variants: Vec<String>,
    /// The CI-sized run: one one-plant field, baseline only, time scale 10.
    #[arg(long)]
    quick: bool,
    /// Seconds one trial may take before it is stopped and reported unfinished.
    #[arg(long, default_value_t = 600)]
    trial_timeout_s: u64,
}

#[derive(Subcommand)]
enum ConfigCommand {
    /// Validate a config file and print the effective configuration.
    Check { file: PathBuf },
}

fn load_config(path: &std::path::Path) -> Option<pepper_config::Config> {
    match pepper_config::load(path) {
        Ok(c) => Some(c),
        Err(e) => {
            eprintln!("{e}");
            None
        }
    }
}

fn main() -> ExitCode {
    pepper_shared_types::stage::init_stage_logging();
    let cli = Cli::parse();
    match cli.command {
        Command::Effector(args) => pepper_hwio::cli::run(Ok(&args)),
        Command::Arm(args) => pepper_hwio::cli::run(Err(&args)),
        Command::Log(args) => tool(pepper_planning::log_cli::run_log(&args)),
        Command::Calibrate {
            command: CalibrateCommand::HandEye(args),
        } => tool(pepper_planning::hand_eye::run_hand_eye(&args).map(|_| ())),
        Command::Calibrate {
            command: CalibrateCommand::Simulate(args),
        } => tool(pepper_planning::hand_eye_sim::run_calibrate_sim(&args)),
        Command::Calibrate {
            command: CalibrateCommand::Collect(args),
        } => tool(pepper_planning::hand_eye_collect::run_collect(&args).map(|_| ())),
        Command::Track(args) => tool(pepper_tracking::run_track(&args)),
        Command::Detect(args) => match pepper_supervisor::detect::run_detect(&args) {
            Ok(outcome) => {
                if pepper_supervisor::detect::report(&args.out, &outcome) {
                    ExitCode::SUCCESS
                } else {
                    ExitCode::FAILURE
                }
            }
            Err(e) => {
                eprintln!("pepper detect: {e:#}");
                ExitCode::from(2)
            }
        },
        Command::Eval {
            command: EvalCommand::Tracking(args),
        } => tool(pepper_tracking::run_eval_tracking(&args)),
        Command::Eval {
            command: EvalCommand::Figures { dir },
        } => tool(pepper_supervisor::figures::from_report(&dir).map(|written| {
            for w in written {
                eprintln!("figure {} and {}", w.png.display(), w.svg.display());
            }
        })),
        Command::Eval {
            command: EvalCommand::Harvest(a),
        } => {
            let opts = pepper_supervisor::eval_harvest::EvalHarvestOptions {
                base_config: a.config,
                out: a.out,
                seeds: (0..if a.quick { 1 } else { a.trials.max(1) })
                    .map(|i| a.seed + u64::from(i))
                    .collect(),
                plants: if a.quick { 1 } else { a.plants.max(1) },
                time_scale: if a.quick { 10.0 } else { a.time_scale },
                ablations: !(a.quick || a.no_ablations),
                only: a.variants,
                trial_timeout: Duration::from_secs(a.trial_timeout_s.max(10)),
            };
            tool(pepper_supervisor::eval_harvest::run_eval_harvest(&opts).map(|_| ()))
        }
        Command::Record { config, out, seconds } => {
            let capture = match pepper_supervisor::child::stage_binary("capture") {
                Ok(p) => p,
                Err(e) => {
                    eprintln!("{e}");
                    return ExitCode::FAILURE;
                }
            };
            let status = std::process::Command::new(capture)
                .arg("--config")
                .arg(&config)
                .arg("record")
                .arg("--out")
                .arg(&out)
                .arg("--seconds")
                .arg(seconds.to_string())
                .status();
            match status {
                Ok(s) if s.success() => ExitCode::SUCCESS,
                Ok(_) => ExitCode::FAILURE,
                Err(e) => {
                    eprintln!("cannot run pepper-capture: {e}");
                    ExitCode::FAILURE
                }
            }
        }
        Command::Config {
            command: ConfigCommand::Check { file },
        } => match pepper_config::load(&file) {
            Ok(c) => {
                print!("{}", c.to_toml());
                ExitCode::SUCCESS
            }
            Err(e) => {
                eprintln!("{e}");
                ExitCode::from(2)
            }
        },
        Command::Status { config, json } => {
            let Some(cfg) = load_config(&config) else {
                return ExitCode::from(2);
            };
            match pepper_supervisor::observe::read_status(&cfg, Duration::from_secs(3)) {
                Ok(Some(s)) => {
                    pepper_supervisor::observe::print_status(&s, json);
                    ExitCode::SUCCESS
                }
                Ok(None) => {
                    eprintln!("no supervisor is running for namespace {:?}", cfg.ipc.namespace);
                    ExitCode::FAILURE
                }
                Err(e) => {
                    eprintln!("{e:#}");
                    ExitCode::FAILURE
                }
            }
        }
        Command::Top { config, json } => {
            let Some(cfg) = load_config(&config) else {
                return ExitCode::from(2);
            };
            match pepper_supervisor::observe::top(&cfg, json) {
                Ok(()) => ExitCode::SUCCESS,
                Err(e) => {
                    eprintln!("{e:#}");
                    ExitCode::FAILURE
                }
            }
        }
        Command::Chaos {
            config,
            seed,
            kills,
            min_gap_ms,
            max_gap_ms,
            recover_timeout_s,
            finish_timeout_s,
            json,
            figures,
        } => {
            let Some(cfg) = load_config(&config) else {
                return ExitCode::from(2);
            };
            let opts = pepper_supervisor::chaos::ChaosOptions {
                config_path: config,
                seed,
                kills,
                min_gap: Duration::from_millis(min_gap_ms.min(max_gap_ms)),
                max_gap: Duration::from_millis(max_gap_ms),
                recover_timeout: Duration::from_secs(recover_timeout_s.max(1)),
                finish_timeout: (finish_timeout_s > 0).then(|| Duration::from_secs(finish_timeout_s)),
            };
            match pepper_supervisor::chaos::run_chaos(&cfg, &opts) {
                Ok(report) => {
                    if json {
                        println!("{}", report.json());
                    } else {
                        report.print();
                    }
                    if let Some(dir) = &figures {
                        match pepper_supervisor::figures::chaos(dir, &report) {
                            Ok(w) => w.iter().for_each(|f| eprintln!("figure {}", f.png.display())),
                            Err(e) => eprintln!("chaos figures not written: {e}"),
                        }
                    }
                    let bad = report.not_recovered() > 0
                        || report.duplicate_picks.unwrap_or(0) > 0
                        || report.lost_records.unwrap_or(0) > 0;
                    if bad {
                        ExitCode::FAILURE
                    } else {
                        ExitCode::SUCCESS
                    }
                }
                Err(e) => {
                    eprintln!("{e:#}");
                    ExitCode::FAILURE
                }
            }
        }
        Command::Sim { command } => match pepper_sim::cli::run_sim_command(command) {
            Ok(()) => ExitCode::SUCCESS,
            Err(e) => {
                eprintln!("pepper sim: {e:#}");
                ExitCode::FAILURE
            }
        },
        Command::Run { config, duration_s } => {
            let cfg = match pepper_config::load(&config) {
                Ok(c) => c,
                Err(e) => {
                    eprintln!("{e}");
                    return ExitCode::from(2);
                }
            };
            let duration = match duration_s {
                Some(s) if s.is_finite() && s > 0.0 => Some(Duration::from_secs_f64(s)),
                Some(s) => {
                    eprintln!("--duration-s must be a positive number of seconds; got {s}");
                    return ExitCode::from(2);
                }
                None => None,
            };
            match run(
                &cfg,
                &RunOptions {
                    config_path: config,
                    duration,
                    ..Default::default()
                },
            ) {
                Ok(summary) => {
                    for (stage, n) in &summary.restarts {
                        if *n > 0 {
                            log::info!("{stage} was restarted {n} time(s)");
                        }
                    }
                    ExitCode::SUCCESS
                }
                Err(e) => {
                    log::error!("{e}");
                    ExitCode::FAILURE
                }
            }
        }
    }
}
