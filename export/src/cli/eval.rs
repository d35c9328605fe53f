//! `lidarseg-export eval`.

use std::collections::BTreeMap;
use std::path::PathBuf;

use anyhow::Context;
use lidarseg_export::dataset::perturb::Perturbation;
use lidarseg_export::eval::metrics::Scores;
use lidarseg_export::eval::run::RunEvaluation;
use lidarseg_export::eval::saved::score_saved;
use lidarseg_export::eval::subject::{Subject, select_frames};
use lidarseg_runtime::classes::DatasetClasses;
use lidarseg_runtime::scan::dataset::Dataset;

use super::model_args::ModelArgs;
use super::scan_bar::ScanBar;

/// Arguments of `eval`.
#[derive(Debug, clap::Args)]
#[command(group(clap::ArgGroup::new("scored").required(true).args(["checkpoint", "bundle", "predictions"])))]
pub struct EvalArgs {
    #[command(flatten)]
    model: ModelArgs,
    /// Score the predictions saved under this root (`sequences/NN/predictions/*.label`, raw
    /// ids, as `predict` and `lidarseg replay --save-predictions` write them) instead of a
    /// model.
    #[arg(long, conflicts_with_all = ["checkpoint", "bundle", "perturb"])]
    predictions: Option<PathBuf>,
    /// Also score the model on perturbed scans, one evaluation per perturbation, beside the
    /// unperturbed one: `NAME=VALUE` items (remission-gain, remission-constant,
    /// remission-noise, remission-dark, beam-dropout, range-noise, ring-elevation, tilt), comma
    /// separated; `remission` and `sensor` stand for the standard sets.
    #[arg(long, value_delimiter = ',')]
    perturb: Vec<String>,
    /// Where to write the scores as JSON (default for a run: RUN/eval-SPLIT.json, or
    /// RUN/perturb-SPLIT.json with --perturb; a bundle or predictions: none).
    #[arg(long)]
    json: Option<PathBuf>,
}

/// Runs `eval`.
pub fn run(args: &EvalArgs) -> anyhow::Result<()> {
    let perturbations = perturbations(&args.perturb)?;
    let what = args.model.describe();
    if let Some(predictions) = &args.predictions {
        let classes = DatasetClasses::load_or_built_in(args.model.classes.as_deref())?;
        let dataset = Dataset::open(&args.model.data)?;
        let frames = select_frames(
            &classes,
            &dataset,
            &args.model.data,
            &args.model.selection()?,
        )?;
        let mut bar = ScanBar::new("score");
        let evaluation = score_saved(predictions, &classes, &frames, &mut |d, n| bar.update(d, n))
            .with_context(|| format!("scoring {}", predictions.display()))?;
        print!("{}", evaluation.to_markdown());
        return write_json(args.json.clone(), &evaluation.scores);
    }
    let model = args
        .model
        .model()
        .context("one of --checkpoint, --bundle or --predictions is needed")?;
    let mut subject = Subject::open(&model, &args.model.data, &args.model.selection()?)
        .with_context(|| format!("opening {what}"))?;
    let knn = !args.model.no_knn;
    let mut score = |perturbation: Option<Perturbation>| -> anyhow::Result<RunEvaluation> {
        let label = perturbation.map_or("evaluate".to_string(), |p| p.to_string());
        let mut bar = ScanBar::new(label);
        subject
            .evaluate(knn, perturbation, &mut |d, n| bar.update(d, n))
            .with_context(|| format!("evaluating {what}"))
    };
    let plain = score(None)?;
    print!("{}", plain.to_markdown());
    let default_json = args.model.checkpoint.as_ref().map(|run| {
        let name = if perturbations.is_empty() {
            "eval"
        } else {
            "perturb"
        };
        run.join(format!("{name}-{}.json", args.model.split))
    });
    if perturbations.is_empty() {
        return write_json(args.json.clone().or(default_json), &plain.scores);
    }
    let mut table = String::from(
        "\n| perturbation | mIoU_b | change | mIoU_b (classes present) | mIoU_n | mIoU |\n|---|---:|---:|---:|---:|---:|\n",
    );
    let row = |name: &str, s: &Scores| {
        format!(
            "| {name} | {:.1} | {:+.1} | {:.1} | {:.1} | {:.1} |\n",
            s.miou_base,
            s.miou_base - plain.scores.miou_base,
            s.miou_base_present,
            s.miou_novel,
            s.miou
        )
    };
    table.push_str(&row("none", &plain.scores));
    let mut all = BTreeMap::from([("none".to_string(), plain.scores.clone())]);
    for p in perturbations {
        let evaluation = score(Some(p))?;
        table.push_str(&row(&p.to_string(), &evaluation.scores));
        all.insert(p.to_string(), evaluation.scores);
    }
    print!("{table}");
    write_json(args.json.clone().or(default_json), &all)
}

/// The perturbations the `--perturb` items name, the standard sets expanded.
fn perturbations(items: &[String]) -> anyhow::Result<Vec<Perturbation>> {
    let mut out = Vec::new();
    for item in items {
        match item.trim() {
            "remission" => out.extend(Perturbation::remission_set()),
            "sensor" => out.extend(Perturbation::sensor_set()),
            other => out.push(other.parse::<Perturbation>()?),
        }
    }
    Ok(out)
}

fn write_json(path: Option<PathBuf>, value: &impl serde::Serialize) -> anyhow::Result<()> {
    if let Some(path) = path {
        let text = serde_json::to_string_pretty(value)?;
        lidarseg_runtime::fs::write_atomic(&path, text.as_bytes())?;
        println!("scores written to {}", path.display());
    }
    Ok(())
}
