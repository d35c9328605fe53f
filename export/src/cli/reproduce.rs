//! `lidarseg-export reproduce`.

use std::path::PathBuf;

use anyhow::Context;
use lidarseg_export::fewshot::method::Method;
use lidarseg_export::fewshot::reproduce::{Grid, MissingCells, reproduce};
use lidarseg_export::report::tables::table_one;

use super::fewshot_args::AdaptArgs;
use super::train::Progress;

/// Arguments of `reproduce`.
#[derive(Debug, clap::Args)]
pub struct ReproduceArgs {
    /// The base model and the schedule of every cell.
    #[command(flatten)]
    adapt: AdaptArgs,
    /// The dataset root (SemanticKITTI layout).
    #[arg(long)]
    data: PathBuf,
    /// Shot counts, comma-separated.
    #[arg(long, value_delimiter = ',', default_value = "10,20,50,100")]
    shots: Vec<usize>,
    /// Methods, comma-separated (table order).
    #[arg(
        long,
        value_delimiter = ',',
        default_value = "gfss,gfss-dyn,lwf,ours,ours-head"
    )]
    methods: Vec<String>,
    /// Seeds of the shots and of the training, comma-separated: each is one run of every
    /// method on the same shots, and the tables give the mean and deviation over them.
    #[arg(long, value_delimiter = ',', default_value = "0")]
    seeds: Vec<u64>,
    /// Write the tables of the finished cells only, training none (a grid's progress).
    #[arg(long)]
    finished_only: bool,
    /// The output directory: one run per cell under `cells/`, the tables and the plot.
    #[arg(long)]
    out: PathBuf,
}

/// Runs `reproduce`.
pub fn run(args: &ReproduceArgs) -> anyhow::Result<()> {
    let config = args.adapt.schedule()?;
    let base = args.adapt.base();
    let methods = args
        .methods
        .iter()
        .map(|m| Method::named(m))
        .collect::<Result<Vec<_>, _>>()?;
    let mut shots = args.shots.clone();
    anyhow::ensure!(
        !shots.is_empty() && shots.iter().all(|&s| s > 0),
        "--shots must list positive shot counts"
    );
    shots.sort_unstable();
    shots.dedup();
    let seeds = args.seeds.clone();
    anyhow::ensure!(!seeds.is_empty(), "--seeds must list at least one seed");
    if let Some(twice) = (1..seeds.len()).find(|&i| seeds[..i].contains(&seeds[i])) {
        anyhow::bail!("--seeds lists seed {} twice", seeds[twice]);
    }
    let grid = Grid {
        base: &base,
        data: &args.data,
        out: &args.out,
        methods,
        shots,
        seeds,
        config: &config,
        missing: if args.finished_only {
            MissingCells::Skip
        } else {
            MissingCells::Train
        },
    };
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("creating {}", args.out.display()))?;
    let mut progress = Progress::new(0);
    let cells = reproduce(&grid, &mut progress, &mut |c| {
        log::info!(
            "{} at {} shots, seed {}: mIoU_b {:.1} mIoU_n {:.1} mIoU {:.1} ({:.0} s{})",
            c.method,
            c.shots,
            c.seed,
            c.scores.miou_base,
            c.scores.miou_novel,
            c.scores.miou,
            c.seconds,
            if c.seconds == 0.0 { ", read back" } else { "" }
        );
    })
    .with_context(|| format!("reproducing into {}", args.out.display()))?;
    // Beside the tables it made, and only then: a grid refused half-way (a cell of another
    // base bundle, say) leaves the command of the committed tables in place.
    let command: Vec<String> = std::env::args().collect();
    let command_file = args.out.join("command.txt");
    lidarseg_runtime::fs::write_atomic(
        &command_file,
        format!("{}\n", command.join(" ")).as_bytes(),
    )
    .with_context(|| format!("writing {}", command_file.display()))?;
    println!("{}", table_one(&cells, &grid.shots).0);
    println!(
        "tables (table1/2/3 .md .csv), results.json, plot.svg and command.txt written to {}",
        args.out.display()
    );
    Ok(())
}
