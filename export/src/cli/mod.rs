//! Command-line parsing, one module per subcommand.

mod deploy;
mod eval;
mod export;
mod fewshot_args;
mod finetune;
mod holdout;
mod import;
mod keys;
mod model_args;
mod predict;
mod render;
mod reproduce;
mod scan_bar;
mod stats;
mod synth;
mod train;
mod upgrade;

use clap::{Parser, Subcommand};

/// Synthetic data, training, few-shot adaptation, evaluation and bundles for lidarseg.
#[derive(Debug, Parser)]
#[command(name = "lidarseg-export", version, about)]
pub struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Generates a synthetic SemanticKITTI dataset with a simulated LiDAR.
    Synth(synth::SynthArgs),
    /// Writes other datasets' scan files (KITTI, nuScenes) as an unlabelled sequence in the
    /// SemanticKITTI layout.
    Import(import::ImportArgs),
    /// Prints per-split, per-class point counts and scans containing each class.
    Stats(stats::StatsArgs),
    /// Draws one scan (range image and bird's-eye view, class colours) into a PNG.
    Render(render::RenderArgs),
    /// Trains the base model (weighted CE + Lovasz-softmax) into a run directory.
    TrainBase(train::TrainBaseArgs),
    /// Scores a run's latest checkpoint, a bundle or saved predictions point-wise on a
    /// split (per-class IoU, mIoU), optionally under perturbations of the scans.
    Eval(eval::EvalArgs),
    /// Labels a split or sequences with a run's checkpoint or a bundle and writes the
    /// predictions in the SemanticKITTI benchmark's layout (raw ids).
    Predict(predict::PredictArgs),
    /// Adapts a base run or a deployed bundle to the novel classes from a few scans per class
    /// with one method.
    Finetune(finetune::FineTuneArgs),
    /// Splits labelled scans by azimuth into points to learn from and points to score, so
    /// that a model adapted on a scan is scored only where it did not learn.
    Holdout(holdout::HoldoutArgs),
    /// Runs every method at every shot count on the same shots (resumable) and writes the
    /// paper's Tables I-III and a plot.
    Reproduce(reproduce::ReproduceArgs),
    /// Writes a run's latest checkpoint as an ONNX model bundle (or a head-only bundle).
    Export(export::ExportArgs),
    /// Writes a bundle again with today's ONNX writer from its own files (same weights, a
    /// faster graph), checked in tract against the bundle before it is written.
    Upgrade(upgrade::UpgradeArgs),
    /// Copies a bundle atomically into a running runtime's bundle root and asks it to load
    /// the bundle; prints the runtime's answer.
    Deploy(deploy::DeployArgs),
    /// Makes an Ed25519 key pair for signing bundles.
    Keygen(keys::KeygenArgs),
    /// Signs bundles (writes their manifest.sig) so that a runtime trusting the key serves
    /// them.
    Sign(keys::SignArgs),
}

/// Runs the parsed command.
pub fn run(cli: Cli) -> anyhow::Result<()> {
    match cli.command {
        Command::Synth(a) => synth::run(&a),
        Command::Import(a) => import::run(&a),
        Command::Stats(a) => stats::run(&a),
        Command::Render(a) => render::run(&a),
        Command::TrainBase(a) => train::run(&a),
        Command::Eval(a) => eval::run(&a),
        Command::Predict(a) => predict::run(&a),
        Command::Finetune(a) => finetune::run(&a),
        Command::Holdout(a) => holdout::run(&a),
        Command::Reproduce(a) => reproduce::run(&a),
        Command::Export(a) => export::run(&a),
        Command::Upgrade(a) => upgrade::run(&a),
        Command::Deploy(a) => deploy::run(&a),
        Command::Keygen(a) => keys::run_keygen(&a),
        Command::Sign(a) => keys::run_sign(&a),
    }
}
