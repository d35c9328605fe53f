//! `lidarseg-export synth`.

use std::path::PathBuf;

use anyhow::Context;
use indicatif::{ProgressBar, ProgressStyle};
use lidarseg_export::synth::{self, SynthConfig};
use lidarseg_runtime::classes::{DatasetClasses, SplitName};
use lidarseg_runtime::scan::sensor::SensorConfig;

/// Arguments of `synth`.
#[derive(Debug, clap::Args)]
pub struct SynthArgs {
    /// Output root: sequences go to OUT/sequences/NN. An existing dataset made with other
    /// arguments, or any other non-empty directory, is refused without --force.
    #[arg(long)]
    out: PathBuf,
    /// Sequences to generate: `00-10`, `8`, `0,3,8-10`.
    #[arg(long, default_value = "00-10")]
    sequences: String,
    /// Frames per sequence [default: 200, and 600 for the validation sequences].
    #[arg(long)]
    frames: Option<u32>,
    /// Frames of each validation sequence (the classes file's valid split) [default: --frames
    /// if given, else 600]: one short drive holds too few trucks and buses to measure them.
    #[arg(long)]
    valid_frames: Option<u32>,
    /// Dataset seed: the same arguments give byte-identical files.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Sensor revolutions between written frames (1 = consecutive 10 Hz scans).
    #[arg(long, default_value_t = synth::DEFAULT_STRIDE)]
    stride: u32,
    /// The simulated sensor.
    #[arg(long, default_value = "configs/sensors/hdl64.toml")]
    sensor: PathBuf,
    /// Dataset classes (the validation split and the preview colours).
    #[arg(long, default_value = "configs/semantic-kitti.toml")]
    classes: PathBuf,
    /// Replace the generated sequences' directories even if OUT holds other data.
    #[arg(long)]
    force: bool,
    /// Also draw frame 0 of the first sequence into this PNG.
    #[arg(long)]
    preview: Option<PathBuf>,
}

/// Runs `synth`.
pub fn run(args: &SynthArgs) -> anyhow::Result<()> {
    let sensor = SensorConfig::load(&args.sensor)?;
    let classes = DatasetClasses::load(&args.classes)?;
    let cfg = SynthConfig {
        out: args.out.clone(),
        sequences: synth::parse_sequences(&args.sequences)?,
        frames: args.frames.unwrap_or(synth::DEFAULT_FRAMES),
        valid: classes.split_sequences(SplitName::Valid).to_vec(),
        valid_frames: args
            .valid_frames
            .or(args.frames)
            .unwrap_or(synth::DEFAULT_VALID_FRAMES),
        seed: args.seed,
        stride: args.stride,
        sensor,
        force: args.force,
    };
    let bar = ProgressBar::new(cfg.total_frames());
    bar.set_style(
        ProgressStyle::with_template("{bar:40} {pos}/{len} scans {per_sec} eta {eta}")
            .context("progress bar template")?,
    );
    let tick = || bar.inc(1);
    let summary = synth::generate(&cfg, &tick)?;
    bar.finish_and_clear();
    log::info!(
        "wrote {} scans ({} points, {:.0} points/scan) to {} in {:.1} s",
        summary.scans,
        summary.points,
        summary.points as f64 / summary.scans.max(1) as f64,
        cfg.out.display(),
        summary.seconds
    );
    println!(
        "{:.1} scans/s ({} x {} rays per scan, {} threads)",
        summary.scans_per_second(),
        cfg.sensor.beams,
        cfg.sensor.physics.azimuth_steps,
        rayon::current_num_threads()
    );
    if let Some(png) = &args.preview {
        let seq = cfg.sequences[0];
        super::render::render_frame(&cfg.out, seq, 0, &cfg.sensor, &classes, png)?;
        log::info!("preview of sequence {seq:02} frame 0: {}", png.display());
    }
    Ok(())
}
