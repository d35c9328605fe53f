//! `lidarseg-export predict`.

use std::path::PathBuf;

use anyhow::Context;
use lidarseg_export::eval::subject::Subject;
use lidarseg_runtime::scan::predictions::PredictionWriter;

use super::model_args::ModelArgs;
use super::scan_bar::ScanBar;

/// Arguments of `predict`.
#[derive(Debug, clap::Args)]
#[command(group(clap::ArgGroup::new("scored").required(true).args(["checkpoint", "bundle"])))]
pub struct PredictArgs {
    #[command(flatten)]
    model: ModelArgs,
    /// Root of the predictions: `OUT/sequences/NN/predictions/XXXXXX.label`, one raw label id
    /// per point, the layout of the SemanticKITTI benchmark and of semantic-kitti-api.
    #[arg(long)]
    out: PathBuf,
}

/// Runs `predict`.
pub fn run(args: &PredictArgs) -> anyhow::Result<()> {
    let what = args.model.describe();
    let model = args
        .model
        .model()
        .context("one of --checkpoint or --bundle is needed")?;
    let mut subject = Subject::open(&model, &args.model.data, &args.model.selection()?)
        .with_context(|| format!("opening {what}"))?;
    let mut writer = PredictionWriter::new(&args.out, subject.classes());
    let mut bar = ScanBar::new("predict");
    let total = subject.frames().len();
    bar.update(0, total);
    let mut done = 0;
    subject
        .label(!args.model.no_knn, &mut |frame, _, predicted| {
            writer.write(frame.sequence, frame.index, predicted)?;
            done += 1;
            bar.update(done, total);
            Ok(())
        })
        .with_context(|| format!("predicting with {what}"))?;
    println!(
        "{total} scans labelled by {what}; predictions under {}",
        args.out.join("sequences").display()
    );
    Ok(())
}
